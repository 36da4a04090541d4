#version 330
// Semi-transparent ghost: premultiplied colour and, in alpha, how much of the video to keep
// (1 - opacity; the framebuffer is cleared to (0, 0, 0, 1)), so that compositing is
// out = frame * keep + premultiplied, and multisample resolves average both correctly.
// Shading is computed per vertex (ghost.vert): a CPU rasteriser pays per fragment.
in vec4 v_shade;
out vec4 f_color;
void main() {
    f_color = v_shade;
}
