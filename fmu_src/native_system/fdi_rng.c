/*
 * fdi_rng.c -- numpy.random.default_rng(seed).normal in C99, bit for bit (docs/native_system.md, "The noise
 * stream"):
 *
 *   seeding   numpy.random.SeedSequence(seed).generate_state(4, uint64): the entropy word(s) of the seed
 *             hashed into a pool of four 32-bit words (hashmix, mix), the pool expanded to eight 32-bit
 *             words, read as four little-endian 64-bit words v0..v3;
 *   PCG64     numpy's default bit generator: a 128-bit LCG (multiplier 2549297995355413924 * 2^64 +
 *             4865540595714422341) with the XSL-RR output; initstate = v0:v1, initseq = v2:v3,
 *             inc = initseq << 1 | 1, state = 0, step, state += initstate, step; every draw steps, then
 *             outputs rotr64(hi ^ lo, hi >> 58) of the new state;
 *   normal    numpy's random_standard_normal: one 64-bit draw r; idx = r & 0xff, then r >>= 8, the sign
 *             bit r & 1, rabs = (r >> 1) & (2^52 - 1), x = rabs * wi[idx]; accepted at once when
 *             rabs < ki[idx], else the tail (idx 0, two uniforms (u >> 11) * 2^-53 per try through
 *             log1p) or the wedge (one uniform against exp(-x^2 / 2)); normal(0, sigma) is 0 + sigma * z.
 *
 * The ziggurat tables (ki, wi, fi) are generated into fdi_ziggurat.h from the numpy this FMU was built with.
 * 128-bit arithmetic on pairs of 64-bit words (ISO C99 has no 128-bit integer).
 */
#include <math.h>
#include <stdint.h>

#include "fdi_sys.h"
#include "fdi_ziggurat.h"

#define MULT_HI 2549297995355413924ULL
#define MULT_LO 4865540595714422341ULL

/* (ah:al) * (bh:bl) mod 2^128 */
static void mul128(uint64_t ah, uint64_t al, uint64_t bh, uint64_t bl, uint64_t *rh, uint64_t *rl)
{
    const uint64_t m32 = 0xffffffffULL;
    uint64_t a0 = al & m32, a1 = al >> 32, b0 = bl & m32, b1 = bl >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & m32) + (p10 & m32);
    *rl = (p00 & m32) | (mid << 32);
    *rh = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32) + ah * bl + al * bh;
}

static void add128(uint64_t *h, uint64_t *l, uint64_t bh, uint64_t bl)
{
    uint64_t lo = *l + bl;
    *h = *h + bh + (lo < bl ? 1u : 0u);
    *l = lo;
}

static void step(fdi_pcg64 *g)
{
    mul128(g->state_hi, g->state_lo, MULT_HI, MULT_LO, &g->state_hi, &g->state_lo);
    add128(&g->state_hi, &g->state_lo, g->inc_hi, g->inc_lo);
}

uint64_t fdi_pcg64_next(fdi_pcg64 *g)
{
    uint64_t x;
    unsigned rot;
    step(g);
    x = g->state_hi ^ g->state_lo;
    rot = (unsigned)(g->state_hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

/* numpy.random.SeedSequence (bit_generator.pyx): pool of four uint32 words */
#define INIT_A 0x43b0d7e5u
#define MULT_A 0x931e8875u
#define INIT_B 0x8b51f9ddu
#define MULT_B 0x58f38dedu
#define MIX_MULT_L 0xca01f9ddu
#define MIX_MULT_R 0x4973f715u

static uint32_t hashmix(uint32_t value, uint32_t *hash_const)
{
    value ^= *hash_const;
    *hash_const *= MULT_A;
    value *= *hash_const;
    value ^= value >> 16;
    return value;
}

static uint32_t mix(uint32_t x, uint32_t y)
{
    uint32_t r = MIX_MULT_L * x - MIX_MULT_R * y;
    r ^= r >> 16;
    return r;
}

void fdi_pcg64_seed(fdi_pcg64 *g, uint32_t seed)
{
    uint32_t pool[4], hc = INIT_A, hb = INIT_B, w[8];
    uint64_t v[4];
    int i, j;
    /* the seed's entropy is one uint32 word (any seed below 2^32; 0 is the word 0) */
    for (i = 0; i < 4; ++i) {
        pool[i] = hashmix(i == 0 ? seed : 0u, &hc);
    }
    for (i = 0; i < 4; ++i) {
        for (j = 0; j < 4; ++j) {
            if (i != j) {
                pool[j] = mix(pool[j], hashmix(pool[i], &hc));
            }
        }
    }
    for (i = 0; i < 8; ++i) {  /* generate_state(4, uint64): 8 uint32 words cycling over the pool */
        uint32_t d = pool[i % 4];
        d ^= hb;
        hb *= MULT_B;
        d *= hb;
        d ^= d >> 16;
        w[i] = d;
    }
    for (i = 0; i < 4; ++i) {
        v[i] = (uint64_t)w[2 * i] | ((uint64_t)w[2 * i + 1] << 32);
    }
    /* pcg64_set_seed(state, seed = v[0:2], inc = v[2:4]): pcg_setseq_128_srandom_r */
    g->inc_hi = (v[2] << 1) | (v[3] >> 63);
    g->inc_lo = (v[3] << 1) | 1u;
    g->state_hi = 0;
    g->state_lo = 0;
    step(g);
    add128(&g->state_hi, &g->state_lo, v[0], v[1]);
    step(g);
}

static double next_double(fdi_pcg64 *g)
{
    return (double)(fdi_pcg64_next(g) >> 11) * (1.0 / 9007199254740992.0);
}

double fdi_standard_normal(fdi_pcg64 *g)
{
    for (;;) {
        uint64_t r = fdi_pcg64_next(g);
        int idx = (int)(r & 0xff);
        int sign;
        uint64_t rabs;
        double x;
        r >>= 8;
        sign = (int)(r & 0x1);
        rabs = (r >> 1) & 0x000fffffffffffffULL;
        x = (double)rabs * fdi_zig_wi[idx];
        if (sign) {
            x = -x;
        }
        if (rabs < fdi_zig_ki[idx]) {
            return x;  /* 99.3 % of the draws */
        }
        if (idx == 0) {
            for (;;) {
                double xx = -FDI_ZIG_INV_R * log1p(-next_double(g));
                double yy = -log1p(-next_double(g));
                if (yy + yy > xx * xx) {
                    return ((rabs >> 8) & 0x1) ? -(FDI_ZIG_R + xx) : FDI_ZIG_R + xx;
                }
            }
        }
        if ((fdi_zig_fi[idx - 1] - fdi_zig_fi[idx]) * next_double(g) + fdi_zig_fi[idx] < exp(-0.5 * x * x)) {
            return x;
        }
    }
}
