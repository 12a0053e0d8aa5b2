/* A received message's checks and its mix in one read of the data: XXH3-64 of the payload, whether every
 * float32 value is finite, and (mix_checked) the weighted running average written over the message.
 *
 * A receiver checks a message before it mixes it: its checksum, then that no value is a NaN or an
 * infinity, then lerp(average so far, message, weight). As separate passes (the xxhash package, a float
 * sum, torch's lerp_) that reads a 1.26 MB FADNet message three times; here one loop reads each 64-byte
 * stripe once, hashes it, tests it and overwrites it with the mix. The hash is XXH3's 64-bit hash with
 * the default secret and seed 0, as the xxhash package computes it, for inputs longer than 240 bytes
 * (the caller uses the package for shorter ones, which XXH3 hashes by other rules); the mix rounds as
 * torch's lerp does (dfl.flat checks that at import). tests/test_flat_kernel.py compares both with
 * their references.
 *
 * On x86-64 with AVX2 and FMA a stripe is two 256-bit registers; elsewhere a scalar loop computes the
 * same values. Built by setuptools at install as dfl._xxh3 (optional: without a C compiler dfl makes
 * the separate passes, with identical results). The GIL is released while the data is read.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <math.h>
#include <string.h>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define DFL_X86 1
#include <immintrin.h>
#endif

/* XXH3's default secret: 192 bytes that are part of the hash's definition. */
static const uint8_t SECRET[192] = {
    0xb8, 0xfe, 0x6c, 0x39, 0x23, 0xa4, 0x4b, 0xbe, 0x7c, 0x01, 0x81, 0x2c, 0xf7, 0x21, 0xad, 0x1c,
    0xde, 0xd4, 0x6d, 0xe9, 0x83, 0x90, 0x97, 0xdb, 0x72, 0x40, 0xa4, 0xa4, 0xb7, 0xb3, 0x67, 0x1f,
    0xcb, 0x79, 0xe6, 0x4e, 0xcc, 0xc0, 0xe5, 0x78, 0x82, 0x5a, 0xd0, 0x7d, 0xcc, 0xff, 0x72, 0x21,
    0xb8, 0x08, 0x46, 0x74, 0xf7, 0x43, 0x24, 0x8e, 0xe0, 0x35, 0x90, 0xe6, 0x81, 0x3a, 0x26, 0x4c,
    0x3c, 0x28, 0x52, 0xbb, 0x91, 0xc3, 0x00, 0xcb, 0x88, 0xd0, 0x65, 0x8b, 0x1b, 0x53, 0x2e, 0xa3,
    0x71, 0x64, 0x48, 0x97, 0xa2, 0x0d, 0xf9, 0x4e, 0x38, 0x19, 0xef, 0x46, 0xa9, 0xde, 0xac, 0xd8,
    0xa8, 0xfa, 0x76, 0x3f, 0xe3, 0x9c, 0x34, 0x3f, 0xf9, 0xdc, 0xbb, 0xc7, 0xc7, 0x0b, 0x4f, 0x1d,
    0x8a, 0x51, 0xe0, 0x4b, 0xcd, 0xb4, 0x59, 0x31, 0xc8, 0x9f, 0x7e, 0xc9, 0xd9, 0x78, 0x73, 0x64,
    0xea, 0xc5, 0xac, 0x83, 0x34, 0xd3, 0xeb, 0xc3, 0xc5, 0x81, 0xa0, 0xff, 0xfa, 0x13, 0x63, 0xeb,
    0x17, 0x0d, 0xdd, 0x51, 0xb7, 0xf0, 0xda, 0x49, 0xd3, 0x16, 0x55, 0x26, 0x29, 0xd4, 0x68, 0x9e,
    0x2b, 0x16, 0xbe, 0x58, 0x7d, 0x47, 0xa1, 0xfc, 0x8f, 0xf8, 0xb8, 0xd1, 0x7a, 0xd0, 0x31, 0xce,
    0x45, 0xcb, 0x3a, 0x8f, 0x95, 0x16, 0x04, 0x28, 0xaf, 0xd7, 0xfb, 0xca, 0xbb, 0x4b, 0x40, 0x7e,
};

#define P32_1 0x9E3779B1ULL
#define P32_2 0x85EBCA77ULL
#define P32_3 0xC2B2AE3DULL
#define P64_1 0x9E3779B185EBCA87ULL
#define P64_2 0xC2B2AE3D27D4EB4FULL
#define P64_3 0x165667B19E3779F9ULL
#define P64_4 0x85EBCA77C2B2AE63ULL
#define P64_5 0x27D4EB2F165667C5ULL

enum {
    STRIPE = 64,                          /* bytes folded into the eight accumulators at a time */
    STRIPES_PER_BLOCK = (192 - 64) / 8,   /* each stripe moves 8 bytes further into the secret */
    BLOCK = STRIPE * STRIPES_PER_BLOCK,   /* bytes between two scrambles of the accumulators */
    SCRAMBLE_KEY = 192 - 64,              /* where the scramble's key sits in the secret */
    LAST_KEY = 192 - 64 - 7,              /* the key of the final (overlapping) stripe */
    MERGE_KEY = 11,                       /* the key of the final merge */
    SHORTEST = 241,                       /* shorter inputs are hashed by other rules */
};

#define EXPONENT 0x7f800000U  /* a float32 with every exponent bit set is an infinity or a NaN */

static inline uint64_t read64(const uint8_t *p) {
    uint64_t v;
    memcpy(&v, p, 8);  /* little-endian hosts only (see module init) */
    return v;
}

static inline uint64_t fold128(uint64_t a, uint64_t b) {
    __uint128_t product = (__uint128_t)a * b;
    return (uint64_t)product ^ (uint64_t)(product >> 64);
}

static uint64_t finish(const uint64_t acc[8], size_t len) {
    uint64_t h = (uint64_t)len * P64_1;
    for (int i = 0; i < 4; i++)
        h += fold128(acc[2 * i] ^ read64(SECRET + MERGE_KEY + 16 * i),
                     acc[2 * i + 1] ^ read64(SECRET + MERGE_KEY + 16 * i + 8));
    h ^= h >> 37;
    h *= 0x165667919E3779F9ULL;
    return h ^ (h >> 32);
}

static void start(uint64_t acc[8]) {
    const uint64_t init[8] = {P32_3, P64_1, P64_2, P64_3, P64_4, P32_2, P64_5, P32_1};
    memcpy(acc, init, sizeof init);
}

/* Whether any of n float32 words is non-finite. */
static int any_bad(const uint8_t *p, size_t n) {
    uint32_t bad = 0;
    for (size_t i = 0; i < n; i++) {
        uint32_t w;
        memcpy(&w, p + 4 * i, 4);
        bad |= (w & EXPONENT) == EXPONENT;
    }
    return bad != 0;
}

/* ----------------------------------------------------------------------------------- scalar */

static inline void stripe_scalar(uint64_t acc[8], const uint8_t *p, const uint8_t *key) {
    for (int i = 0; i < 8; i++) {
        uint64_t v = read64(p + 8 * i), k = v ^ read64(key + 8 * i);
        acc[i ^ 1] += v;
        acc[i] += (k & 0xFFFFFFFFULL) * (k >> 32);
    }
}

static inline void scramble_scalar(uint64_t acc[8]) {
    for (int i = 0; i < 8; i++) {
        uint64_t a = acc[i];
        a ^= a >> 47;
        a ^= read64(SECRET + SCRAMBLE_KEY + 8 * i);
        acc[i] = a * P32_1;
    }
}

/* What a pass does besides hashing: test finiteness, and mix the words into a base (see mix_checked). */
typedef struct {
    int check;           /* test every float32 word for finiteness */
    const float *base;   /* with mix: the other operand of the lerp, same length; NULL for no mix */
    float weight;        /* the lerp's weight */
} Pass;

/* torch's lerp, word by word and with the same rounding: base + w * (x - base) for |w| < 0.5, else
 * x - (1 - w) * (x - base), each one fused multiply-add (-(1 - w) is w - 1 exactly). */
static inline float lerp1(float base, float x, float w) {
    int small = w < 0.5f && w > -0.5f;
    return fmaf(small ? w : w - 1.0f, x - base, small ? base : x);
}

static void mix_words(uint8_t *p, const float *base, size_t n, float w) {
    for (size_t i = 0; i < n; i++) {
        float x;
        memcpy(&x, p + 4 * i, 4);
        x = lerp1(base[i], x, w);
        memcpy(p + 4 * i, &x, 4);
    }
}

/* The stripes before the final one: (len - 1) / 64 of them, scrambled after every block. Returns whether a
 * non-finite word was seen (with pass->check); with pass->base, mixes each stripe once it is hashed. */
static int body_scalar(uint64_t acc[8], uint8_t *p, size_t len, const Pass *pass) {
    size_t stripes = (len - 1) / STRIPE;
    int bad = 0;
    for (size_t s = 0; s < stripes; s++) {
        stripe_scalar(acc, p + s * STRIPE, SECRET + 8 * (s % STRIPES_PER_BLOCK));
        if (pass->check)
            bad |= any_bad(p + s * STRIPE, STRIPE / 4);
        if (pass->base)
            mix_words(p + s * STRIPE, pass->base + s * (STRIPE / 4), STRIPE / 4, pass->weight);
        if (s % STRIPES_PER_BLOCK == STRIPES_PER_BLOCK - 1)
            scramble_scalar(acc);
    }
    return bad;
}

/* ------------------------------------------------------------------------------------ AVX2 */

#ifdef DFL_X86
#define AVX2 __attribute__((target("avx2,fma")))
#define PREFETCH 512  /* bytes ahead of the stripe being read: a cold message streams from memory */

AVX2 static inline void stripe_avx2(__m256i acc[2], __m256i *bad, uint8_t *p, const uint8_t *key,
                                    int check, const float *base, __m256 coeff, int small) {
    _mm_prefetch((const char *)(p + PREFETCH), _MM_HINT_T0);
    for (int h = 0; h < 2; h++) {
        __m256i v = _mm256_loadu_si256((const __m256i *)(p + 32 * h));
        __m256i k = _mm256_xor_si256(v, _mm256_loadu_si256((const __m256i *)(key + 32 * h)));
        __m256i product = _mm256_mul_epu32(k, _mm256_srli_epi64(k, 32));  /* low half times high half */
        __m256i swapped = _mm256_shuffle_epi32(v, _MM_SHUFFLE(1, 0, 3, 2));  /* word i goes to i ^ 1 */
        acc[h] = _mm256_add_epi64(acc[h], _mm256_add_epi64(product, swapped));
        if (check) {
            __m256i e = _mm256_set1_epi32((int)EXPONENT);
            *bad = _mm256_or_si256(*bad, _mm256_cmpeq_epi32(_mm256_and_si256(v, e), e));
        }
        if (base) {  /* lerp1 on eight words */
            if (h == 0)
                _mm_prefetch((const char *)base + PREFETCH, _MM_HINT_T0);
            __m256 x = _mm256_castsi256_ps(v), b = _mm256_loadu_ps(base + 8 * h);
            __m256 mixed = _mm256_fmadd_ps(coeff, _mm256_sub_ps(x, b), small ? b : x);
            _mm256_storeu_ps((float *)(p + 32 * h), mixed);
        }
    }
}

AVX2 static inline void scramble_avx2(__m256i acc[2]) {
    const __m256i prime = _mm256_set1_epi64x((long long)P32_1);
    for (int h = 0; h < 2; h++) {
        __m256i a = _mm256_xor_si256(acc[h], _mm256_srli_epi64(acc[h], 47));
        a = _mm256_xor_si256(a, _mm256_loadu_si256((const __m256i *)(SECRET + SCRAMBLE_KEY + 32 * h)));
        __m256i low = _mm256_mul_epu32(a, prime), high = _mm256_mul_epu32(_mm256_srli_epi64(a, 32), prime);
        acc[h] = _mm256_add_epi64(low, _mm256_slli_epi64(high, 32));
    }
}

/* One specialisation per kind of pass, so the loop carries no tests it does not need. */
#define BODY_AVX2(NAME, CHECK, MIX)                                                                           \
    AVX2 static int NAME(uint64_t acc64[8], uint8_t *p, size_t len, const Pass *pass) {                       \
        __m256i acc[2] = {_mm256_loadu_si256((const __m256i *)acc64),                                         \
                          _mm256_loadu_si256((const __m256i *)(acc64 + 4))};                                  \
        __m256i bad = _mm256_setzero_si256();                                                                 \
        int small = pass->weight < 0.5f && pass->weight > -0.5f;                                              \
        __m256 coeff = _mm256_set1_ps(small ? pass->weight : pass->weight - 1.0f);                           \
        size_t stripes = (len - 1) / STRIPE;                                                                  \
        for (size_t s = 0; s < stripes; s++) {                                                                \
            stripe_avx2(acc, &bad, p + s * STRIPE, SECRET + 8 * (s % STRIPES_PER_BLOCK), CHECK,              \
                        MIX ? pass->base + s * (STRIPE / 4) : NULL, coeff, small);                           \
            if (s % STRIPES_PER_BLOCK == STRIPES_PER_BLOCK - 1)                                               \
                scramble_avx2(acc);                                                                           \
        }                                                                                                     \
        _mm256_storeu_si256((__m256i *)acc64, acc[0]);                                                        \
        _mm256_storeu_si256((__m256i *)(acc64 + 4), acc[1]);                                                  \
        return !_mm256_testz_si256(bad, bad);                                                                 \
    }
BODY_AVX2(body_avx2_hash, 0, 0)
BODY_AVX2(body_avx2_check, 1, 0)
BODY_AVX2(body_avx2_mix, 1, 1)
#endif

static int use_avx2 = 0;

/* XXH3-64 of len (> 240) bytes as they were on entry; with pass->check, *bad tells whether any of the len / 4
 * float32 words is non-finite (len a multiple of 4); with pass->base, every word is then lerped (lerp1) into
 * the buffer right after the hash has read it. The final stripe, which XXH3 reads once more and which
 * overlaps the body's last stripe, is copied before the body can mix any of it. */
static uint64_t hash_long(uint8_t *p, size_t len, const Pass *pass, int *bad) {
    uint64_t acc[8];
    uint8_t last[STRIPE];
    memcpy(last, p + len - STRIPE, STRIPE);
    start(acc);
    int found;
#ifdef DFL_X86
    if (use_avx2)
        found = pass->base ? body_avx2_mix(acc, p, len, pass)
              : pass->check ? body_avx2_check(acc, p, len, pass) : body_avx2_hash(acc, p, len, pass);
    else
#endif
        found = body_scalar(acc, p, len, pass);
    stripe_scalar(acc, last, SECRET + LAST_KEY);
    size_t done = (len - 1) / STRIPE * STRIPE;  /* bytes the body covered; the rest only the final stripe does */
    if (pass->check)
        *bad = found | any_bad(p + done, (len - done) / 4);
    if (pass->base)
        mix_words(p + done, pass->base + done / 4, (len - done) / 4, pass->weight);
    return finish(acc, len);
}

static int too_short(Py_ssize_t len, int words) {
    if (len >= SHORTEST && (!words || len % 4 == 0))
        return 0;
    PyErr_Format(PyExc_ValueError, "needs more than 240 bytes%s, got %zd", words ? " in float32 words" : "", len);
    return 1;
}

/* xxh3_64 and xxh3_64_finite: the hash of a buffer, with or without the finiteness test. */
static PyObject *hash_buffer(PyObject *args, int check) {
    Py_buffer view;
    if (!PyArg_ParseTuple(args, "y*", &view))
        return NULL;
    if (too_short(view.len, check)) {
        PyBuffer_Release(&view);
        return NULL;
    }
    Pass pass = {check, NULL, 0.0f};
    uint64_t h;
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    h = hash_long(view.buf, (size_t)view.len, &pass, &bad);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&view);
    if (!check)
        return PyLong_FromUnsignedLongLong(h);
    return Py_BuildValue("(NO)", PyLong_FromUnsignedLongLong(h), bad ? Py_False : Py_True);
}

static PyObject *xxh3_64(PyObject *self, PyObject *args) {
    return hash_buffer(args, 0);
}

static PyObject *xxh3_64_finite(PyObject *self, PyObject *args) {
    return hash_buffer(args, 1);
}

static PyObject *mix_checked(PyObject *self, PyObject *args) {
    Py_buffer base, box;
    float weight;
    if (!PyArg_ParseTuple(args, "y*w*f", &base, &box, &weight))
        return NULL;
    PyObject *result = NULL;
    if (too_short(box.len, 1)) {
    } else if (base.len != box.len) {
        PyErr_Format(PyExc_ValueError, "base has %zd bytes, the message %zd", base.len, box.len);
    } else if ((const char *)base.buf < (const char *)box.buf + box.len
               && (const char *)box.buf < (const char *)base.buf + base.len) {
        PyErr_SetString(PyExc_ValueError, "base and message overlap");
    } else {
        Pass pass = {1, base.buf, weight};
        uint64_t h;
        int bad = 0;
        Py_BEGIN_ALLOW_THREADS
        h = hash_long(box.buf, (size_t)box.len, &pass, &bad);
        Py_END_ALLOW_THREADS
        result = Py_BuildValue("(NO)", PyLong_FromUnsignedLongLong(h), bad ? Py_False : Py_True);
    }
    PyBuffer_Release(&base);
    PyBuffer_Release(&box);
    return result;
}

static PyObject *isa(PyObject *self, PyObject *unused) {
    return PyUnicode_FromString(use_avx2 ? "avx2" : "scalar");
}

static PyObject *set_isa(PyObject *self, PyObject *args) {
    const char *name;
    if (!PyArg_ParseTuple(args, "s", &name))
        return NULL;
    if (strcmp(name, "scalar") == 0) {
        use_avx2 = 0;
    } else if (strcmp(name, "avx2") == 0) {
#ifdef DFL_X86
        if (!__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma")) {
            PyErr_SetString(PyExc_ValueError, "this CPU lacks AVX2 or FMA");
            return NULL;
        }
        use_avx2 = 1;
#else
        PyErr_SetString(PyExc_ValueError, "built without AVX2 code (not x86-64)");
        return NULL;
#endif
    } else {
        PyErr_Format(PyExc_ValueError, "unknown instruction set %s (known: scalar, avx2)", name);
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"xxh3_64", xxh3_64, METH_VARARGS, "xxh3_64(buffer) -> XXH3's 64-bit hash of a buffer of more than 240 bytes."},
    {"xxh3_64_finite", xxh3_64_finite, METH_VARARGS,
     "xxh3_64_finite(buffer) -> (hash, all finite): the hash and whether every float32 word is finite, in one pass."},
    {"mix_checked", mix_checked, METH_VARARGS,
     "mix_checked(base, message, weight) -> (hash, all finite) of the message as received, which then holds\n"
     "lerp(base, message, weight) word by word, rounded as torch.lerp rounds it."},
    {"isa", isa, METH_NOARGS, "isa() -> 'avx2' or 'scalar': the loop in use."},
    {"set_isa", set_isa, METH_VARARGS, "set_isa(name): use the 'avx2' or the 'scalar' loop (for tests)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "dfl._xxh3", .m_doc = NULL, .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__xxh3(void) {
#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
    PyErr_SetString(PyExc_ImportError, "dfl._xxh3 reads words as little-endian; this host is not");
    return NULL;
#endif
#ifdef DFL_X86
    __builtin_cpu_init();
    use_avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#endif
    return PyModule_Create(&module);
}
