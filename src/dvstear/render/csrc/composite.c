/*
 * dvstear: ghost tiles composited onto an 8-bit, 3-channel frame, one pass per tile row.
 *
 * Written by hand because no library does this step in one pass: with OpenCV it takes six
 * (upsample, split colour, extract keep, replicate keep, multiply, add), each a trip through
 * memory plus a Python call per tile, and blending was the largest cost of the compositor on a
 * 2-core CPU. Here each row of a tile is upsampled, split and blended while in the L1 cache.
 *
 * Same results as dvstear.render.ghost.composite_layer's OpenCV path (tested to be equal):
 *   frame = round(frame * keep / 255) + premultiplied      (saturated)
 * where a layer pixel is (premultiplied colour in the frame's channel order, keep); at scale 2
 * the layer is upsampled as OpenCV's pyrUp does (layer pixel a + j at image pixel 2j, kernel
 * [1 6 1] / 8 on even and [4 4] / 8 on odd pixels in each direction), from tiles that carry an
 * apron of a = 1 layer pixel all round, so no border rule is ever needed.
 *
 * Build (scripts/setup.sh): cc -O3 -mssse3 -fPIC -shared -o _composite.so composite.c
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef __SSSE3__
#include <tmmintrin.h>
#endif

/* dst: n pixels of 3 bytes; src: n pixels of 4 bytes (colour, keep) */
static void blend_row(uint8_t *dst, const uint8_t *src, int n)
{
    int u = 0;
#ifdef __SSSE3__
    const __m128i shuf_col = _mm_setr_epi8(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1);
    const __m128i shuf_keep = _mm_setr_epi8(3, 3, 3, 7, 7, 7, 11, 11, 11, 15, 15, 15, -1, -1, -1, -1);
    const __m128i zero = _mm_setzero_si128(), half = _mm_set1_epi16(128);
    /* four pixels a step: 16 bytes of dst are loaded, 12 of them stored */
    for (; u + 6 <= n; u += 4) {
        __m128i p = _mm_loadu_si128((const __m128i *)(src + 4 * u));
        __m128i col = _mm_shuffle_epi8(p, shuf_col), k = _mm_shuffle_epi8(p, shuf_keep);
        __m128i f = _mm_loadu_si128((const __m128i *)(dst + 3 * u));
        __m128i lo = _mm_add_epi16(_mm_mullo_epi16(_mm_unpacklo_epi8(f, zero), _mm_unpacklo_epi8(k, zero)), half);
        __m128i hi = _mm_add_epi16(_mm_mullo_epi16(_mm_unpackhi_epi8(f, zero), _mm_unpackhi_epi8(k, zero)), half);
        lo = _mm_srli_epi16(_mm_add_epi16(lo, _mm_srli_epi16(lo, 8)), 8);  /* exact round(x / 255) */
        hi = _mm_srli_epi16(_mm_add_epi16(hi, _mm_srli_epi16(hi, 8)), 8);
        __m128i v = _mm_adds_epu8(_mm_packus_epi16(lo, hi), col);
        _mm_storel_epi64((__m128i *)(dst + 3 * u), v);
        uint32_t tail = (uint32_t)_mm_cvtsi128_si32(_mm_srli_si128(v, 8));
        memcpy(dst + 3 * u + 8, &tail, 4);
    }
#endif
    for (; u < n; u++) {
        const uint8_t *p = src + 4 * u;
        uint8_t *d = dst + 3 * u;
        for (int c = 0; c < 3; c++) {
            uint32_t t = (uint32_t)d[c] * p[3] + 128u;
            uint32_t v = ((t + (t >> 8)) >> 8) + p[c];
            d[c] = (uint8_t)(v > 255u ? 255u : v);
        }
    }
}

/*
 * frame:  first byte of the image; rows of width * 3 bytes, row_stride bytes apart
 * layer:  the tiles' RGBA pixels one after another (tile k: (th + 2a) x (tw + 2a) x 4 bytes)
 * tiles:  ntiles x (x0, y0, tw, th): image position of the tile proper, its size in layer pixels
 * scale:  1 (apron 0) or 2 (apron 1)
 * returns 0; -1 for a tile outside the frame or a bad scale; -2 when out of memory
 */
int dv_composite_tiles(uint8_t *frame, int64_t row_stride, int32_t width, int32_t height,
                       const uint8_t *layer, const int32_t *tiles, int32_t ntiles, int32_t scale)
{
    if (scale != 1 && scale != 2) return -1;
    const int a = scale == 2 ? 1 : 0;
    int max_tw = 1;
    for (int k = 0; k < ntiles; k++) {
        const int32_t *t = tiles + 4 * k;
        if (t[0] < 0 || t[1] < 0 || t[2] <= 0 || t[3] <= 0) return -1;
        if ((int64_t)t[0] + (int64_t)t[2] * scale > width) return -1;
        if ((int64_t)t[1] + (int64_t)t[3] * scale > height) return -1;
        if (t[2] > max_tw) max_tw = t[2];
    }
    const int TWmax = max_tw + 2 * a;
    int16_t *v = malloc((size_t)TWmax * 4 * sizeof(int16_t));
    uint8_t *e = malloc((size_t)max_tw * 4), *o = malloc((size_t)max_tw * 4);
    uint32_t *up = malloc((size_t)max_tw * 2 * sizeof(uint32_t));
    if (!v || !e || !o || !up) {
        free(v); free(e); free(o); free(up);
        return -2;
    }
    const uint8_t *src = layer;
    for (int k = 0; k < ntiles; k++) {
        const int32_t x0 = tiles[4 * k], y0 = tiles[4 * k + 1], tw = tiles[4 * k + 2], th = tiles[4 * k + 3];
        const int TW = tw + 2 * a, TH = th + 2 * a, nv = TW * 4, ne = tw * 4;
        if (scale == 1) {
            for (int y = 0; y < th; y++)
                blend_row(frame + (int64_t)(y0 + y) * row_stride + 3 * x0, src + (size_t)y * TW * 4, tw);
        } else {
            for (int i = 1; i <= th; i++) {
                const uint8_t *l0 = src + (size_t)(i - 1) * nv, *l1 = l0 + nv, *l2 = l1 + nv;
                for (int par = 0; par < 2; par++) {
                    /* vertical: even rows [1 6 1], odd rows [4 4] (x 8) */
                    if (par == 0)
                        for (int m = 0; m < nv; m++) v[m] = (int16_t)(l0[m] + 6 * l1[m] + l2[m]);
                    else
                        for (int m = 0; m < nv; m++) v[m] = (int16_t)(4 * (l1[m] + l2[m]));
                    /* horizontal, the same kernels: even and odd output pixels (x 64 in all) */
                    for (int m = 0; m < ne; m++) {
                        e[m] = (uint8_t)((v[m] + 6 * v[m + 4] + v[m + 8] + 32) >> 6);
                        o[m] = (uint8_t)((4 * (v[m + 4] + v[m + 8]) + 32) >> 6);
                    }
                    for (int q = 0; q < tw; q++) {
                        memcpy(up + 2 * q, e + 4 * q, 4);
                        memcpy(up + 2 * q + 1, o + 4 * q, 4);
                    }
                    blend_row(frame + (int64_t)(y0 + 2 * (i - 1) + par) * row_stride + 3 * x0,
                              (const uint8_t *)up, 2 * tw);
                }
            }
            (void)TH;
        }
        src += (size_t)TW * TH * 4;
    }
    free(v); free(e); free(o); free(up);
    return 0;
}
