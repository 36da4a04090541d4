// OpenCV's lens model (k1 k2 p1 p2 k3 k4 k5 k6) per vertex, shared by the shaders that draw
// straight into the raw (distorted) endoscope image: ghost.vert and lit_lens.vert.
// dvstear.render.lens is its numpy twin (the tests project with both).
uniform float u_dist[8];             // k1 k2 p1 p2 k3 k4 k5 k6
uniform float u_r2_max;              // distortion is continued linearly beyond this radius^2

vec2 distortion_shift(vec2 xy) {
    // distorted - undistorted normalised coordinates, continued linearly outside u_r2_max
    float r2 = dot(xy, xy);
    float s = 1.0;
    if (r2 > u_r2_max) {
        s = sqrt(u_r2_max / r2);
        xy *= s;
        r2 = u_r2_max;
    }
    float r4 = r2 * r2;
    float r6 = r4 * r2;
    float radial = (1.0 + u_dist[0] * r2 + u_dist[1] * r4 + u_dist[4] * r6)
                 / (1.0 + u_dist[5] * r2 + u_dist[6] * r4 + u_dist[7] * r6);
    vec2 d = xy * radial;
    d.x += 2.0 * u_dist[2] * xy.x * xy.y + u_dist[3] * (r2 + 2.0 * xy.x * xy.x);
    d.y += u_dist[2] * (r2 + 2.0 * xy.y * xy.y) + 2.0 * u_dist[3] * xy.x * xy.y;
    return (d - xy) / s;
}
