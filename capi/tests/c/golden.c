/*
 * Golden test of the tetrad C API (run by capi/tests/c/run.sh).
 *
 *   golden FRAMES.npy LOOP.npy [GOLDEN.txt]
 *
 * Denoises fixed shipped frames through the C handle with fixed configs and prints one line
 * "name digest" per output: the 64-bit FNV-1a (offset 0xcbf29ce484222325, prime
 * 0x100000001b3) of the output's raw bytes (float or double values, little-endian, the frames
 * one after another in call order). FRAMES.npy: the first 5 frames of the stack are used
 * (data/oopao-vlt/frames_mag14_noisy_i8.npy); LOOP.npy: the first 20 frames, for the loop
 * mode (data/loop-vlt/frames_mag15_loop200.npy). Both |i1 or <f4, (frames, rows, cols), C
 * order.
 *
 * With GOLDEN.txt (capi/tests/c/golden.txt: "name digest" lines, '#' comments), every output
 * is compared with its recorded digest; a differing, missing or unknown output is named on
 * stderr and the exit status is 1. Without it, the digests are only printed.
 */
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tetrad.h"

#define FRAMES 5
#define LOOP_FRAMES 20
#define MAX_OUTPUTS 128

/* ---- FNV-1a over little-endian value bytes ---- */

typedef struct {
    uint64_t h;
} Fnv;

static void fnv_init(Fnv *f) { f->h = 0xcbf29ce484222325ULL; }

static void fnv_bytes(Fnv *f, const unsigned char *p, size_t n) {
    for (size_t i = 0; i < n; i++) {
        f->h ^= p[i];
        f->h *= 0x100000001b3ULL;
    }
}

static void fnv_f32(Fnv *f, const float *v, size_t n) {
    for (size_t i = 0; i < n; i++) {
        uint32_t bits;
        memcpy(&bits, &v[i], 4);
        unsigned char b[4];
        for (int k = 0; k < 4; k++) b[k] = (unsigned char)(bits >> (8 * k));
        fnv_bytes(f, b, 4);
    }
}

static void fnv_f64(Fnv *f, const double *v, size_t n) {
    for (size_t i = 0; i < n; i++) {
        uint64_t bits;
        memcpy(&bits, &v[i], 8);
        unsigned char b[8];
        for (int k = 0; k < 8; k++) b[k] = (unsigned char)(bits >> (8 * k));
        fnv_bytes(f, b, 8);
    }
}

/* ---- the outputs ---- */

typedef struct {
    char name[64];
    uint64_t digest;
} Output;

static Output outputs[MAX_OUTPUTS];
static size_t n_outputs = 0;
static int errors = 0;

static void record(const char *name, uint64_t digest) {
    if (n_outputs == MAX_OUTPUTS) {
        fprintf(stderr, "golden: more than %d outputs\n", MAX_OUTPUTS);
        exit(2);
    }
    snprintf(outputs[n_outputs].name, sizeof outputs[n_outputs].name, "%s", name);
    outputs[n_outputs].digest = digest;
    n_outputs++;
    printf("%s %016" PRIx64 "\n", name, digest);
}

/* ---- a minimal .npy reader: |i1 or <f4, C order ---- */

typedef struct {
    size_t frames, rows, cols;
    float *values;
} Stack;

static size_t read_le(const unsigned char *p, size_t n) {
    size_t v = 0;
    for (size_t i = 0; i < n; i++) v |= (size_t)p[i] << (8 * i);
    return v;
}

static int stack_read(const char *path, Stack *out) {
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
    if (!buf || len < 12 || fread(buf, 1, (size_t)len, f) != (size_t)len ||
        memcmp(buf, "\x93NUMPY", 6) != 0) {
        fprintf(stderr, "%s: not a readable .npy file\n", path);
        fclose(f);
        free(buf);
        return -1;
    }
    fclose(f);
    size_t hstart = buf[6] == 1 ? 10 : 12;
    size_t hlen = read_le(buf + 8, buf[6] == 1 ? 2 : 4);
    int rc = -1;
    char *header = NULL;
    if (hstart + hlen > (size_t)len) goto done;
    header = malloc(hlen + 1);
    memcpy(header, buf + hstart, hlen);
    header[hlen] = '\0';
    int is_i1 = strstr(header, "'|i1'") != NULL, is_f4 = strstr(header, "'<f4'") != NULL;
    const char *sh = strstr(header, "'shape'");
    const char *fo = strstr(header, "'fortran_order': False");
    if ((!is_i1 && !is_f4) || !sh || !fo) goto done;
    unsigned long long a, b, c;
    sh = strchr(sh, '(');
    if (!sh || sscanf(sh, "(%llu, %llu, %llu", &a, &b, &c) != 3) goto done;
    out->frames = (size_t)a;
    out->rows = (size_t)b;
    out->cols = (size_t)c;
    size_t count = out->frames * out->rows * out->cols, width = is_i1 ? 1 : 4;
    const unsigned char *data = buf + hstart + hlen;
    if ((size_t)len - hstart - hlen < count * width) goto done;
    out->values = malloc(count * sizeof(float) + 1);
    for (size_t i = 0; i < count; i++) {
        if (is_i1) {
            out->values[i] = (float)(int8_t)data[i];
        } else {
            uint32_t bits = (uint32_t)read_le(data + 4 * i, 4);
            memcpy(&out->values[i], &bits, 4);
        }
    }
    rc = 0;
done:
    if (rc != 0) fprintf(stderr, "%s: unsupported .npy (want |i1 or <f4, 3-D, C order)\n", path);
    free(header);
    free(buf);
    return rc;
}

/* ---- the cases ---- */

static TetradDenoiser *make(const char *config, unsigned threads) {
    TetradDenoiser *h = tetrad_new(config, threads);
    if (!h) {
        fprintf(stderr, "golden: tetrad_new(\"%s\", %u): %s\n", config, threads,
                tetrad_last_error());
        errors++;
    }
    return h;
}

/* Denoises the first n frames of s in order on one handle (a time series for a loop-mode
 * config) and returns the frames' and the sigmas' digests. */
static int run_series(TetradDenoiser *h, const Stack *s, size_t n, Fnv *frames, Fnv *sigmas) {
    size_t px = s->rows * s->cols;
    float *out = malloc(px * sizeof(float));
    int ok = 1;
    for (size_t i = 0; i < n && ok; i++) {
        float sigma = 0.0f;
        TetradStatus st = tetrad_denoise(h, s->values + i * px, s->rows, s->cols, out, &sigma);
        if (st != TETRAD_STATUS_OK) {
            fprintf(stderr, "golden: frame %zu: status %d: %s\n", i, (int)st,
                    tetrad_last_error());
            errors++;
            ok = 0;
            break;
        }
        fnv_f32(frames, out, px);
        fnv_f32(sigmas, &sigma, 1);
    }
    free(out);
    return ok;
}

/* One handle of `config` on `threads` over the first n frames of s: NAME_frames, NAME_sigma. */
static void series_case(const char *name, const char *config, unsigned threads, const Stack *s,
                        size_t n) {
    TetradDenoiser *h = make(config, threads);
    if (!h) return;
    Fnv f, g;
    fnv_init(&f);
    fnv_init(&g);
    if (run_series(h, s, n, &f, &g)) {
        char key[64];
        snprintf(key, sizeof key, "%s_frames", name);
        record(key, f.h);
        snprintf(key, sizeof key, "%s_sigma", name);
        record(key, g.h);
    }
    tetrad_free(h);
}

/* The fast loop mode of the binary's golden test (--temporal 7 --loop-rotate --loop-mode 6
 * --loop-sigma-refresh 20). */
static const char *FAST_LOOP = "temporal = 7\nloop_rotate = true\nloop_refresh = 6\n"
                               "loop_sigma_refresh = 20\n";

static void loop_reset_case(const Stack *s, size_t n) {
    /* two series on one handle with tetrad_reset between them: the second from scratch */
    TetradDenoiser *h = make(FAST_LOOP, 1);
    if (!h) return;
    Fnv f, g;
    fnv_init(&f);
    fnv_init(&g);
    int ok = run_series(h, s, n, &f, &g);
    if (ok) {
        TetradStatus st = tetrad_reset(h);
        if (st != TETRAD_STATUS_OK) {
            fprintf(stderr, "golden: tetrad_reset: %d %s\n", (int)st, tetrad_last_error());
            errors++;
            ok = 0;
        }
    }
    if (ok && run_series(h, s, n, &f, &g)) {
        record("loop_fast_reset_twice_frames", f.h);
        record("loop_fast_reset_twice_sigma", g.h);
    }
    tetrad_free(h);
}

static void strided_and_f64_cases(const Stack *s, size_t n) {
    TetradDenoiser *h = make("", 1);
    if (!h) return;
    size_t rows = s->rows, cols = s->cols, px = rows * cols, stride = cols + 5;
    float *src = calloc(rows * stride, sizeof(float));
    float *dst = calloc(rows * stride, sizeof(float));
    double *src64 = malloc(px * sizeof(double)), *dst64 = malloc(px * sizeof(double));
    Fnv f, g, f64, g64;
    fnv_init(&f);
    fnv_init(&g);
    fnv_init(&f64);
    fnv_init(&g64);
    int ok = 1;
    for (size_t i = 0; i < n && ok; i++) {
        const float *in = s->values + i * px;
        for (size_t r = 0; r < rows; r++) memcpy(src + r * stride, in + r * cols, cols * 4);
        float sigma = 0.0f;
        TetradStatus st =
            tetrad_denoise_strided(h, src, rows, cols, stride, dst, stride, &sigma);
        if (st != TETRAD_STATUS_OK) {
            fprintf(stderr, "golden: strided frame %zu: %s\n", i, tetrad_last_error());
            errors++;
            ok = 0;
            break;
        }
        for (size_t r = 0; r < rows; r++) fnv_f32(&f, dst + r * stride, cols);
        fnv_f32(&g, &sigma, 1);
        for (size_t k = 0; k < px; k++) src64[k] = in[k];
        double sigma64 = 0.0;
        st = tetrad_denoise_f64(h, src64, rows, cols, dst64, &sigma64);
        if (st != TETRAD_STATUS_OK) {
            fprintf(stderr, "golden: f64 frame %zu: %s\n", i, tetrad_last_error());
            errors++;
            ok = 0;
            break;
        }
        fnv_f64(&f64, dst64, px);
        fnv_f64(&g64, &sigma64, 1);
    }
    if (ok) {
        record("strided_frames", f.h);
        record("strided_sigma", g.h);
        record("f64_frames", f64.h);
        record("f64_sigma", g64.h);
    }
    free(src);
    free(dst);
    free(src64);
    free(dst64);
    tetrad_free(h);
}

/* ---- the golden file ---- */

static int compare(const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "golden: cannot open %s\n", path);
        return 1;
    }
    int bad = 0;
    int seen[MAX_OUTPUTS] = {0};
    char line[256];
    size_t lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        if (line[0] == '#' || line[0] == '\n') continue;
        char name[64];
        uint64_t want;
        if (sscanf(line, "%63s %" SCNx64, name, &want) != 2) {
            fprintf(stderr, "golden: %s:%zu: not a \"name digest\" line\n", path, lineno);
            bad = 1;
            continue;
        }
        size_t i = 0;
        while (i < n_outputs && strcmp(outputs[i].name, name) != 0) i++;
        if (i == n_outputs) {
            fprintf(stderr, "golden: MISSING %s: recorded in %s (digest %016" PRIx64
                            ") but not produced\n",
                    name, path, want);
            bad = 1;
        } else {
            seen[i] = 1;
            if (outputs[i].digest != want) {
                fprintf(stderr, "golden: DIFFERS %s: digest %016" PRIx64 ", golden %016" PRIx64
                                " (%s)\n",
                        name, outputs[i].digest, want, path);
                bad = 1;
            }
        }
    }
    fclose(f);
    for (size_t i = 0; i < n_outputs; i++) {
        if (!seen[i]) {
            fprintf(stderr, "golden: UNKNOWN %s: produced but not in %s\n", outputs[i].name,
                    path);
            bad = 1;
        }
    }
    return bad;
}

int main(int argc, char **argv) {
    if (argc != 3 && argc != 4) {
        fprintf(stderr, "usage: %s FRAMES.npy LOOP.npy [GOLDEN.txt]\n", argv[0]);
        return 2;
    }
    Stack frames, loop;
    if (stack_read(argv[1], &frames) || stack_read(argv[2], &loop)) return 2;
    if (frames.frames < FRAMES || loop.frames < LOOP_FRAMES) {
        fprintf(stderr, "golden: need %d and %d frames\n", FRAMES, LOOP_FRAMES);
        return 2;
    }

    series_case("default_t1", "", 1, &frames, FRAMES);
    series_case("default_pool", "", 0, &frames, FRAMES);
    series_case("default_t2", "", 2, &frames, FRAMES);
    series_case("alpha2.5", "alpha = 2.5\n", 1, &frames, FRAMES);
    series_case("map", "noise = \"map\"\n", 1, &frames, FRAMES);
    series_case("map_ron", "noise = \"map\"\nalpha = 2.0\n[detector]\nron = 1.04\n", 1, &frames,
                FRAMES);
    series_case("gat", "noise = \"gat\"\n", 1, &frames, FRAMES);
    series_case("fit", "noise = \"fit\"\n", 1, &frames, FRAMES);
    series_case("estimator_chen", "estimator = \"chen\"\n", 1, &frames, FRAMES);
    series_case("estimator_mad", "estimator = \"mad\"\n", 1, &frames, FRAMES);
    series_case("sigma3.5", "sigma = 3.5\n", 1, &frames, FRAMES);
    series_case("basis_haar", "basis = \"haar\"\n", 1, &frames, FRAMES);
    series_case("basis_dct", "basis = \"dct\"\n", 1, &frames, FRAMES);
    series_case("basis_bior4.4", "basis = \"bior4.4\"\n", 1, &frames, FRAMES);
    series_case("matching_direct", "matching = \"direct\"\n", 1, &frames, FRAMES);
    series_case("matching_fft", "matching = \"fft\"\n", 1, &frames, FRAMES);
    series_case("pupils_hadamard", "pupils = \"hadamard\"\n", 1, &frames, FRAMES);
    series_case("no_cycle_spin", "cycle_spin = false\ntranslations = [0.0]\n", 1, &frames,
                FRAMES);
    series_case("loop_fast", FAST_LOOP, 1, &frames, FRAMES);
    series_case("loop_fast_pool", FAST_LOOP, 0, &frames, FRAMES);
    series_case("loop_fast_stack20", FAST_LOOP, 1, &loop, LOOP_FRAMES);
    series_case("loop_refresh5_stack20", "loop_refresh = 5\n", 1, &loop, LOOP_FRAMES);
    series_case("default_stack20", "", 1, &loop, LOOP_FRAMES);
    loop_reset_case(&frames, FRAMES);
    strided_and_f64_cases(&frames, FRAMES);

    free(frames.values);
    free(loop.values);
    if (errors) {
        fprintf(stderr, "golden: %d call(s) failed\n", errors);
        return 1;
    }
    if (argc == 4) {
        if (compare(argv[3])) {
            fprintf(stderr, "golden: the C API's outputs differ from %s\n", argv[3]);
            return 1;
        }
        printf("golden: %zu outputs equal to %s\n", n_outputs, argv[3]);
    }
    return 0;
}
