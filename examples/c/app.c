/*
 * app.c: denoise pyramid wavefront sensor frames through the tetrad C API.
 *
 *   app IN.npy OUT.npy [CONFIG.toml]
 *
 * Reads a frame (rows, cols) or a stack of frames (frames, rows, cols) from IN.npy (C order;
 * |i1, |u1, <i2, <u2, <i4, <u4, <f4 or <f8, converted to float as numpy's astype(float32)
 * does), denoises every frame in order with one tetrad handle on the calling thread, and
 * writes the result to OUT.npy (<f4, the same shape). CONFIG.toml is the filter config of
 * `tetrad denoise --config` (the same keys; none: the paper's filter). With a loop key (e.g.
 * examples/filters/loop-fast.toml) the stack is one time series, and the output equals
 * `tetrad denoise IN.npy OUT.npy --config CONFIG.toml` bit for bit; without one each frame is
 * filtered alone, bit for bit the Rust `Denoiser::denoise`.
 *
 * Prints one line: frames, size, the mean of the per-frame noise estimates sigma (e-), the
 * output path. Exit status 0 on success, 1 on an error (its message on stderr), 2 on bad usage.
 *
 * Build against the static library (capi/README.md), from the repository root:
 *
 *   cargo build --release -p tetrad-capi
 *   cc -std=c11 -I capi/include examples/c/app.c target/release/libtetrad.a -lm -lpthread -ldl -o app
 *   ./app data/oopao-vlt/sample_mag14_noisy.npy denoised.npy
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tetrad.h"

/* A whole file in memory (NUL-terminated); NULL with a message on failure. */
static char *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "app: cannot open %s\n", path);
        return NULL;
    }
    char *buf = NULL;
    long n = -1;
    if (fseek(f, 0, SEEK_END) == 0) n = ftell(f);
    if (n >= 0 && fseek(f, 0, SEEK_SET) == 0) buf = malloc((size_t)n + 1);
    if (!buf || fread(buf, 1, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "app: cannot read %s\n", path);
        free(buf);
        fclose(f);
        return NULL;
    }
    fclose(f);
    buf[n] = '\0';
    *len = (size_t)n;
    return buf;
}

/* Little-endian unsigned integer of n bytes. */
static uint64_t le(const unsigned char *p, size_t n) {
    uint64_t v = 0;
    for (size_t i = 0; i < n; i++) v |= (uint64_t)p[i] << (8 * i);
    return v;
}

/* One value of an .npy array as float (`kind`: 'i', 'u' or 'f'; `width` in bytes). */
static float value(const unsigned char *q, char kind, size_t width) {
    uint64_t bits = le(q, width);
    if (kind == 'f' && width == 4) {
        uint32_t b = (uint32_t)bits;
        float v;
        memcpy(&v, &b, 4);
        return v;
    }
    if (kind == 'f') {
        double v;
        memcpy(&v, &bits, 8);
        return (float)v;
    }
    if (kind == 'u') return (float)bits;
    /* signed: sign-extend from `width` bytes */
    if (width < 8 && (bits >> (8 * width - 1)) & 1) bits |= ~(uint64_t)0 << (8 * width);
    return (float)(int64_t)bits;
}

/*
 * Reads an .npy file of rank 2 or 3 into float pixels. Returns the pixels (malloc'd) and sets
 * shape[0..ndim]; NULL with a message on failure.
 */
static float *read_npy(const char *path, size_t shape[3], size_t *ndim) {
    size_t len;
    unsigned char *buf = (unsigned char *)read_file(path, &len);
    if (!buf) return NULL;
    float *pixels = NULL;
    const char *why = "not an .npy file";
    if (len < 12 || memcmp(buf, "\x93NUMPY", 6) != 0) goto fail;
    size_t hstart = buf[6] == 1 ? 10 : 12;
    size_t hlen = (size_t)le(buf + 8, buf[6] == 1 ? 2 : 4);
    why = "truncated header";
    if (hstart + hlen > len) goto fail;
    /* the header is a Python dict literal; buf is NUL-terminated after the data, so cut it */
    char *header = malloc(hlen + 1);
    if (!header) goto fail;
    memcpy(header, buf + hstart, hlen);
    header[hlen] = '\0';
    const char *d = strstr(header, "'descr'");
    const char *fo = strstr(header, "'fortran_order'");
    const char *sh = strstr(header, "'shape'");
    char descr[8] = {0};
    why = "a header without descr, fortran_order or shape";
    if (!d || !fo || !sh || !(d = strchr(d + 7, '\'')) || sscanf(d + 1, "%7[^']", descr) != 1) {
        free(header);
        goto fail;
    }
    why = "Fortran order (only C order is read)";
    if (strncmp(strchr(fo, ':') + 1 + strspn(strchr(fo, ':') + 1, " "), "False", 5) != 0) {
        free(header);
        goto fail;
    }
    *ndim = 0;
    size_t count = 1;
    const char *p = strchr(sh, '(');
    why = "not a frame (rows, cols) or a stack (frames, rows, cols)";
    while (p && *++p && *p != ')') {
        if (*p == ' ' || *p == ',') continue;
        char *end;
        unsigned long long v = strtoull(p, &end, 10);
        if (end == p || *ndim == 3) {
            *ndim = 0;
            break;
        }
        shape[(*ndim)++] = (size_t)v;
        count *= (size_t)v;
        p = end - 1;
    }
    free(header);
    if (*ndim < 2) goto fail;
    /* '|' or '<' (little-endian; one-byte types have no order), then i, u or f and the width */
    char kind = descr[1];
    size_t width = (size_t)strtoul(descr + 2, NULL, 10);
    int ok = (descr[0] == '<' || (descr[0] == '|' && width == 1)) &&
             (((kind == 'i' || kind == 'u') && (width == 1 || width == 2 || width == 4)) ||
              (kind == 'f' && (width == 4 || width == 8)));
    why = "an unsupported dtype (|i1 |u1 <i2 <u2 <i4 <u4 <f4 <f8)";
    if (!ok) goto fail;
    why = "fewer values stored than its shape announces";
    if (len - hstart - hlen < count * width) goto fail;
    why = "out of memory";
    pixels = malloc(count * sizeof(float) + 1);
    if (!pixels) goto fail;
    const unsigned char *data = buf + hstart + hlen;
    for (size_t i = 0; i < count; i++) pixels[i] = value(data + i * width, kind, width);
    free(buf);
    return pixels;
fail:
    fprintf(stderr, "app: %s: %s\n", path, why);
    free(buf);
    return NULL;
}

/* Writes float pixels as a version 1.0 .npy file (<f4, C order); 0 or -1 with a message. */
static int write_npy(const char *path, const size_t *shape, size_t ndim, const float *v) {
    char header[128];
    int n;
    if (ndim == 2)
        n = snprintf(header, sizeof header,
                     "{'descr': '<f4', 'fortran_order': False, 'shape': (%zu, %zu), }",
                     shape[0], shape[1]);
    else
        n = snprintf(header, sizeof header,
                     "{'descr': '<f4', 'fortran_order': False, 'shape': (%zu, %zu, %zu), }",
                     shape[0], shape[1], shape[2]);
    /* pad with spaces and a newline so that the data starts at a multiple of 64 bytes */
    while ((10 + n + 1) % 64 != 0) header[n++] = ' ';
    header[n++] = '\n';
    size_t count = 1;
    for (size_t i = 0; i < ndim; i++) count *= shape[i];
    FILE *f = fopen(path, "wb");
    if (!f) {
        fprintf(stderr, "app: cannot create %s\n", path);
        return -1;
    }
    unsigned char pre[10] = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0,
                             (unsigned char)(n & 0xff), (unsigned char)(n >> 8)};
    int ok = fwrite(pre, 1, 10, f) == 10 && fwrite(header, 1, (size_t)n, f) == (size_t)n;
    for (size_t i = 0; ok && i < count; i++) {
        uint32_t b;
        memcpy(&b, &v[i], 4);
        unsigned char q[4] = {b & 0xff, (b >> 8) & 0xff, (b >> 16) & 0xff, b >> 24};
        ok = fwrite(q, 1, 4, f) == 4;
    }
    if (fclose(f) != 0 || !ok) {
        fprintf(stderr, "app: cannot write %s\n", path);
        return -1;
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 3 || argc > 4) {
        fprintf(stderr, "usage: %s IN.npy OUT.npy [CONFIG.toml]\n", argv[0]);
        return 2;
    }
    size_t shape[3], ndim, len;
    float *frames = read_npy(argv[1], shape, &ndim);
    if (!frames) return 1;
    /* the config: the TOML text itself ("" = the paper's filter) */
    char *config = argc == 4 ? read_file(argv[3], &len) : NULL;
    if (argc == 4 && !config) {
        free(frames);
        return 1;
    }
    size_t n = ndim == 3 ? shape[0] : 1;
    size_t rows = shape[ndim - 2], cols = shape[ndim - 1];
    float *out = malloc(n * rows * cols * sizeof(float) + 1);

    /* threads = 1: the filter runs on this thread (and a loop config keeps its series here) */
    TetradDenoiser *h = tetrad_new(config ? config : "", 1);
    free(config);
    if (!h || !out) {
        fprintf(stderr, "app: %s\n", h ? "out of memory" : tetrad_last_error());
        tetrad_free(h);
        free(frames);
        free(out);
        return 1;
    }
    double sigma_sum = 0.0;
    int rc = 0;
    for (size_t i = 0; i < n; i++) {
        float sigma;
        TetradStatus s = tetrad_denoise(h, frames + i * rows * cols, rows, cols,
                                        out + i * rows * cols, &sigma);
        if (s != TETRAD_STATUS_OK) {
            fprintf(stderr, "app: frame %zu: %s (status %d)\n", i, tetrad_last_error(), (int)s);
            rc = 1;
            break;
        }
        sigma_sum += sigma;
    }
    tetrad_free(h);
    if (rc == 0 && write_npy(argv[2], shape, ndim, out) != 0) rc = 1;
    if (rc == 0)
        printf("%zu frame%s of %zux%zu denoised (mean sigma %.4f e-) into %s\n", n,
               n == 1 ? "" : "s", rows, cols, sigma_sum / (double)n, argv[2]);
    free(frames);
    free(out);
    return rc;
}
