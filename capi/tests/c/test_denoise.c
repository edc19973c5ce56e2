/*
 * C test of the tetrad C API (run by capi/tests/c/run.sh).
 *
 *   test_denoise IN.npy EXPECTED.npy SIGMAS.npy N
 *
 * Denoises the first N frames of IN.npy (a (frames, rows, cols) stack, C order; |i1, |u1,
 * <i2, <f4 or <f8) through the C API, with a calling-thread handle (threads = 1) and a
 * pooled one (threads = 0), and checks the frames and their sigma bit for bit against
 * EXPECTED.npy and SIGMAS.npy (<f4, written by the Rust library); then the strided and
 * double variants, and error cases (bad TOML, NULL pointers, a tiny frame, a NaN pixel).
 * Prints one line per failed check and "N passed, M failed"; exits non-zero on a failure.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tetrad.h"

static int passed = 0, failed = 0;

#define CHECK(cond, ...)                                    \
    do {                                                    \
        if (cond) {                                         \
            passed++;                                       \
        } else {                                            \
            failed++;                                       \
            fprintf(stderr, "FAIL %s:%d: ", __FILE__, __LINE__); \
            fprintf(stderr, __VA_ARGS__);                   \
            fprintf(stderr, "\n");                          \
        }                                                   \
    } while (0)

/* ---- a minimal .npy reader: C order, little-endian or one-byte dtypes ---- */

typedef struct {
    size_t ndim;
    size_t shape[8];
    size_t count;   /* number of values */
    float *values;  /* converted to float (exact for the integer dtypes and <f4) */
    int is_f4;      /* the file held <f4 (the values are its bits) */
} Npy;

static size_t read_le(const unsigned char *p, size_t n) {
    size_t v = 0;
    for (size_t i = 0; i < n; i++) v |= (size_t)p[i] << (8 * i);
    return v;
}

/* Reads `path` into `out`; returns 0 or prints why and returns -1. */
static int npy_read(const char *path, Npy *out) {
    memset(out, 0, sizeof *out);
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "%s: cannot open\n", path);
        return -1;
    }
    fseek(f, 0, SEEK_END);
    long len = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *buf = malloc(len > 0 ? (size_t)len : 1);
    if (!buf || len < 12 || fread(buf, 1, (size_t)len, f) != (size_t)len) {
        fprintf(stderr, "%s: cannot read\n", path);
        fclose(f);
        free(buf);
        return -1;
    }
    fclose(f);
    if (memcmp(buf, "\x93NUMPY", 6) != 0) {
        fprintf(stderr, "%s: not an .npy file\n", path);
        free(buf);
        return -1;
    }
    size_t hlen, hstart;
    if (buf[6] == 1) {
        hlen = read_le(buf + 8, 2);
        hstart = 10;
    } else {
        hlen = read_le(buf + 8, 4);
        hstart = 12;
    }
    if (hstart + hlen > (size_t)len) {
        fprintf(stderr, "%s: truncated header\n", path);
        free(buf);
        return -1;
    }
    char *header = malloc(hlen + 1);
    memcpy(header, buf + hstart, hlen);
    header[hlen] = '\0';
    int rc = -1;
    const char *d = strstr(header, "'descr'");
    const char *fo = strstr(header, "'fortran_order'");
    const char *sh = strstr(header, "'shape'");
    if (!d || !fo || !sh) {
        fprintf(stderr, "%s: header without descr, fortran_order or shape\n", path);
        goto done;
    }
    d = strchr(d + 7, '\'');
    char descr[16] = {0};
    if (!d || sscanf(d + 1, "%15[^']", descr) != 1) goto done;
    if (strstr(fo, "True") && strstr(fo, "True") < strchr(fo, ',')) {
        fprintf(stderr, "%s: Fortran order is not supported\n", path);
        goto done;
    }
    const char *p = strchr(sh, '(');
    if (!p) goto done;
    p++;
    out->count = 1;
    while (*p && *p != ')') {
        while (*p == ' ' || *p == ',') p++;
        if (*p == ')') break;
        char *end;
        unsigned long long v = strtoull(p, &end, 10);
        if (end == p || out->ndim == 8) goto done;
        out->shape[out->ndim++] = (size_t)v;
        out->count *= (size_t)v;
        p = end;
    }
    size_t width;
    if (!strcmp(descr, "|i1") || !strcmp(descr, "|u1")) width = 1;
    else if (!strcmp(descr, "<i2")) width = 2;
    else if (!strcmp(descr, "<f4")) width = 4;
    else if (!strcmp(descr, "<f8")) width = 8;
    else {
        fprintf(stderr, "%s: unsupported dtype %s\n", path, descr);
        goto done;
    }
    const unsigned char *data = buf + hstart + hlen;
    if ((size_t)len - hstart - hlen < out->count * width) {
        fprintf(stderr, "%s: %zu values announced, fewer stored\n", path, out->count);
        goto done;
    }
    out->values = malloc(out->count * sizeof(float) + 1);
    out->is_f4 = !strcmp(descr, "<f4");
    for (size_t i = 0; i < out->count; i++) {
        const unsigned char *q = data + i * width;
        float v;
        if (!strcmp(descr, "|i1")) v = (float)(int8_t)q[0];
        else if (!strcmp(descr, "|u1")) v = (float)q[0];
        else if (width == 2) v = (float)(int16_t)(uint16_t)read_le(q, 2);
        else if (width == 4) {
            uint32_t bits = (uint32_t)read_le(q, 4);
            memcpy(&v, &bits, 4);
        } else {
            uint64_t bits = 0;
            for (int b = 0; b < 8; b++) bits |= (uint64_t)q[b] << (8 * b);
            double x;
            memcpy(&x, &bits, 8);
            v = (float)x;
        }
        out->values[i] = v;
    }
    rc = 0;
done:
    if (rc != 0 && !out->values) fprintf(stderr, "%s: cannot parse header: %s\n", path, header);
    free(header);
    free(buf);
    return rc;
}

/* ---- checks ---- */

static int same_bits(const float *a, const float *b, size_t n, size_t *first) {
    for (size_t i = 0; i < n; i++) {
        uint32_t x, y;
        memcpy(&x, &a[i], 4);
        memcpy(&y, &b[i], 4);
        if (x != y) {
            *first = i;
            return 0;
        }
    }
    return 1;
}

static int message_is(const char *expected) { return strcmp(tetrad_last_error(), expected) == 0; }

static int message_has(const char *part) { return strstr(tetrad_last_error(), part) != NULL; }

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: %s IN.npy EXPECTED.npy SIGMAS.npy N\n", argv[0]);
        return 2;
    }
    Npy in, expected, sigmas;
    if (npy_read(argv[1], &in) || npy_read(argv[2], &expected) || npy_read(argv[3], &sigmas))
        return 2;
    size_t n = (size_t)strtoul(argv[4], NULL, 10);
    if (in.ndim != 3 || expected.ndim != 3 || !expected.is_f4 || !sigmas.is_f4 ||
        expected.shape[0] != n || expected.shape[1] != in.shape[1] ||
        expected.shape[2] != in.shape[2] || sigmas.count != n || n > in.shape[0] || n == 0) {
        fprintf(stderr, "inconsistent inputs (shapes or dtypes)\n");
        return 2;
    }
    size_t rows = in.shape[1], cols = in.shape[2], px = rows * cols;
    printf("tetrad %s: %zu frames of %zux%zu from %s\n", tetrad_version(), n, rows, cols, argv[1]);
    CHECK(strlen(tetrad_version()) > 0, "empty version");

    float *out = malloc(px * sizeof(float));
    /* the frames, bit for bit, for a calling-thread handle and a pooled one */
    unsigned threads[2] = {1, 0};
    for (int t = 0; t < 2; t++) {
        TetradDenoiser *h = tetrad_new("", threads[t]);
        CHECK(h != NULL, "tetrad_new(\"\", %u): %s", threads[t], tetrad_last_error());
        if (!h) continue;
        for (size_t i = 0; i < n; i++) {
            float sigma = -1.0f;
            memset(out, 0xff, px * sizeof(float));
            TetradStatus s = tetrad_denoise(h, in.values + i * px, rows, cols, out, &sigma);
            CHECK(s == TETRAD_STATUS_OK, "frame %zu: status %d: %s", i, (int)s, tetrad_last_error());
            size_t at = 0;
            CHECK(same_bits(out, expected.values + i * px, px, &at),
                  "threads %u, frame %zu: pixel %zu is %.9g, Rust gives %.9g", threads[t], i, at,
                  out[at], expected.values[i * px + at]);
            CHECK(same_bits(&sigma, sigmas.values + i, 1, &at), "frame %zu: sigma %.9g, Rust %.9g",
                  i, sigma, sigmas.values[i]);
            CHECK(message_is(""), "message after a success: %s", tetrad_last_error());
        }
        tetrad_free(h);
    }

    /* strided and double variants on frame 0 */
    TetradDenoiser *h = tetrad_new("", 1);
    CHECK(h != NULL, "tetrad_new: %s", tetrad_last_error());
    size_t stride = cols + 5;
    float *src = calloc(rows * stride, sizeof(float));
    float *dst = calloc(rows * stride, sizeof(float));
    for (size_t r = 0; r < rows; r++) memcpy(src + r * stride, in.values + r * cols, cols * 4);
    TetradStatus s = tetrad_denoise_strided(h, src, rows, cols, stride, dst, stride, NULL);
    CHECK(s == TETRAD_STATUS_OK, "strided: %s", tetrad_last_error());
    int rows_ok = 1;
    for (size_t r = 0; r < rows; r++) {
        size_t at;
        rows_ok &= same_bits(dst + r * stride, expected.values + r * cols, cols, &at);
    }
    CHECK(rows_ok, "strided output differs from the Rust output");
    double *src64 = malloc(px * sizeof(double)), *dst64 = malloc(px * sizeof(double));
    for (size_t i = 0; i < px; i++) src64[i] = in.values[i];
    double sigma64 = 0.0;
    s = tetrad_denoise_f64(h, src64, rows, cols, dst64, &sigma64);
    CHECK(s == TETRAD_STATUS_OK, "f64: %s", tetrad_last_error());
    int f64_ok = sigma64 == (double)sigmas.values[0];
    for (size_t i = 0; i < px; i++) f64_ok &= dst64[i] == (double)expected.values[i];
    CHECK(f64_ok, "double output differs from the Rust output");

    /* error cases: codes and the Rust messages */
    CHECK(tetrad_new("alpha = ", 1) == NULL, "bad TOML accepted");
    CHECK(message_has("config: TOML parse error"), "bad TOML message: %s", tetrad_last_error());
    CHECK(tetrad_new("nosuchkey = 1", 1) == NULL, "unknown key accepted");
    CHECK(message_has("unknown field `nosuchkey`"), "unknown key message: %s", tetrad_last_error());
    CHECK(tetrad_new("alpha = -1.0", 1) == NULL, "alpha < 0 accepted");
    CHECK(message_is("config key 'alpha': must be finite and \xe2\x89\xa5 0, got -1"),
          "alpha message: %s", tetrad_last_error());
    CHECK(tetrad_new(NULL, 1) == NULL, "NULL config accepted");
    s = tetrad_denoise(NULL, in.values, rows, cols, out, NULL);
    CHECK(s == TETRAD_STATUS_NULL_POINTER && message_is("handle is NULL"), "NULL handle: %d %s",
          (int)s, tetrad_last_error());
    s = tetrad_denoise(h, NULL, rows, cols, out, NULL);
    CHECK(s == TETRAD_STATUS_NULL_POINTER && message_is("in is NULL"), "NULL in: %d %s", (int)s,
          tetrad_last_error());
    s = tetrad_denoise(h, in.values, rows, cols, NULL, NULL);
    CHECK(s == TETRAD_STATUS_NULL_POINTER && message_is("out is NULL"), "NULL out: %d %s",
          (int)s, tetrad_last_error());
    s = tetrad_denoise(h, in.values, 0, cols, out, NULL);
    CHECK(s == TETRAD_STATUS_INVALID_ARGUMENT, "zero rows: %d %s", (int)s, tetrad_last_error());
    s = tetrad_denoise(h, in.values, 4, 6, out, NULL);
    CHECK(s == TETRAD_STATUS_FRAME_TOO_SMALL &&
              message_is("frame of 4x6 pixels is smaller than one 8x8 block"),
          "tiny frame: %d %s", (int)s, tetrad_last_error());
    memcpy(src, in.values, px * sizeof(float));
    src[2 * cols + 3] = NAN;
    s = tetrad_denoise(h, src, rows, cols, out, NULL);
    CHECK(s == TETRAD_STATUS_NON_FINITE && message_is("pixel (row 2, col 3) is not finite (NaN)"),
          "NaN pixel: %d %s", (int)s, tetrad_last_error());
    s = tetrad_denoise(h, out, rows, cols, out, NULL);
    CHECK(s == TETRAD_STATUS_INVALID_ARGUMENT && message_has("overlap"), "in place: %d %s", (int)s,
          tetrad_last_error());
    /* the handle still works after errors */
    float sigma = 0.0f;
    s = tetrad_denoise(h, in.values, rows, cols, out, &sigma);
    size_t at = 0;
    CHECK(s == TETRAD_STATUS_OK && same_bits(out, expected.values, px, &at) && message_is(""),
          "after errors: %d %s", (int)s, tetrad_last_error());
    tetrad_free(h);
    tetrad_free(NULL);

    free(out);
    free(src);
    free(dst);
    free(src64);
    free(dst64);
    free(in.values);
    free(expected.values);
    free(sigmas.values);
    printf("%d passed, %d failed\n", passed, failed);
    return failed == 0 ? 0 : 1;
}
