/* log.csv text of a block of rows, in C: the host's log writer (host/logfmt.py) loads this as a shared
 * library. Each double is written as Python's repr writes it: the shortest decimal that reads back as
 * the same double, the nearest of those (Ryu's digit search, Ulf Adams, PLDI 2018), in repr's
 * notation (positional for decimal exponents -4 .. 15, else d.ddde+XX). The few values the short
 * path does not settle (subnormal, inf, nan, and Ryu's rare exact-trailing-zero cases) are
 * left to Python: their cell comes back with length 0.
 *
 * The tables of 5^q and 2^k / 5^q (125 significant bits each) are computed by the Python side and
 * handed over once (logfmt_init). */
#include <stdint.h>
#include <string.h>

__extension__ typedef unsigned __int128 u128;

#define POW5_INV_BITCOUNT 125
#define POW5_BITCOUNT 125
#define POW5_INV_SIZE 342
#define POW5_SIZE 326
#define CELL 32

static uint64_t pow5_inv[POW5_INV_SIZE][2];
static uint64_t pow5[POW5_SIZE][2];

void logfmt_init(const uint64_t *inv, const uint64_t *pos);
long logfmt_cells(const double *x, long n, long cols, const uint8_t *is_int, char *cells, uint8_t *len);
long logfmt_join(const char *cells, const uint8_t *len, long rows, long cols, char *out);

void logfmt_init(const uint64_t *inv, const uint64_t *pos)
{
    memcpy(pow5_inv, inv, sizeof pow5_inv);
    memcpy(pow5, pos, sizeof pow5);
}

static uint32_t pow5bits(int32_t e) { return (uint32_t)(((e * 1217359) >> 19) + 1); }
static uint32_t log10_pow2(int32_t e) { return (uint32_t)((e * 78913) >> 18); }
static uint32_t log10_pow5(int32_t e) { return (uint32_t)((e * 732923) >> 20); }

static int multiple_of_pow5(uint64_t v, uint32_t p)
{
    uint32_t count = 0;
    while (v % 5 == 0) {
        v /= 5;
        ++count;
    }
    return count >= p;
}

static int multiple_of_pow2(uint64_t v, uint32_t p) { return (v & ((1ull << p) - 1)) == 0; }

static uint64_t mul_shift(uint64_t m, const uint64_t *mul, int32_t j)
{
    u128 b0 = (u128)m * mul[0], b2 = (u128)m * mul[1];
    return (uint64_t)(((b0 >> 64) + b2) >> (j - 64));
}

/* The shortest digits of a normal double (mantissa bits, biased exponent): *digits x 10^*exp10;
 * 0 when the exact case needs the general search (left to the caller). */
static int shortest(uint64_t mantissa, uint32_t exponent, uint64_t *digits, int32_t *exp10)
{
    int32_t e2 = (int32_t)exponent - 1023 - 52 - 2;
    uint64_t m2 = (1ull << 52) | mantissa;
    int accept_bounds = (m2 & 1) == 0;
    uint64_t mv = 4 * m2, vr, vp, vm, out;
    uint32_t mm_shift = mantissa != 0 || exponent <= 1;
    int vm_zeros = 0, vr_zeros = 0, round_up = 0;
    int32_t e10, removed = 0;
    if (e2 >= 0) {
        uint32_t q = log10_pow2(e2) - (e2 > 3);
        int32_t k = POW5_INV_BITCOUNT + (int32_t)pow5bits((int32_t)q) - 1;
        int32_t i = -e2 + (int32_t)q + k;
        if (q >= POW5_INV_SIZE)
            return 0;
        e10 = (int32_t)q;
        vr = mul_shift(4 * m2, pow5_inv[q], i);
        vp = mul_shift(4 * m2 + 2, pow5_inv[q], i);
        vm = mul_shift(4 * m2 - 1 - mm_shift, pow5_inv[q], i);
        if (q <= 21) {
            if (mv % 5 == 0)
                vr_zeros = multiple_of_pow5(mv, q);
            else if (accept_bounds)
                vm_zeros = multiple_of_pow5(mv - 1 - mm_shift, q);
            else
                vp -= (uint64_t)multiple_of_pow5(mv + 2, q);
        }
    } else {
        uint32_t q = log10_pow5(-e2) - (-e2 > 1);
        int32_t i = -e2 - (int32_t)q;
        int32_t k = (int32_t)pow5bits(i) - POW5_BITCOUNT;
        int32_t j = (int32_t)q - k;
        if (i >= POW5_SIZE)
            return 0;
        e10 = (int32_t)q + e2;
        vr = mul_shift(4 * m2, pow5[i], j);
        vp = mul_shift(4 * m2 + 2, pow5[i], j);
        vm = mul_shift(4 * m2 - 1 - mm_shift, pow5[i], j);
        if (q <= 1) {
            vr_zeros = 1;
            if (accept_bounds)
                vm_zeros = mm_shift == 1;
            else
                --vp;
        } else if (q < 63) {
            vr_zeros = multiple_of_pow2(mv, q);
        }
    }
    if (vm_zeros || vr_zeros)
        return 0;                      /* an exact bound or an exact tie: Python decides */
    while (vp / 10 > vm / 10) {
        round_up = vr % 10 >= 5;
        vr /= 10;
        vp /= 10;
        vm /= 10;
        ++removed;
    }
    out = vr + (vr == vm || round_up);
    *digits = out;
    *exp10 = e10 + removed;
    return 1;
}

static int put_uint(uint64_t v, char *p)
{
    char tmp[24];
    int n = 0, i;
    do {
        tmp[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    for (i = 0; i < n; ++i)
        p[i] = tmp[n - 1 - i];
    return n;
}

/* repr of one double into p (at most 25 bytes); 0: not settled here. */
static int repr_double(double x, char *p)
{
    uint64_t bits, mantissa, digits;
    uint32_t exponent;
    int32_t exp10, decpt, e;
    char d[24];
    int n, len = 0, i;
    memcpy(&bits, &x, sizeof bits);
    mantissa = bits & ((1ull << 52) - 1);
    exponent = (uint32_t)((bits >> 52) & 0x7ff);
    if (x > -9007199254740992.0 && x < 9007199254740992.0 && x == (double)(int64_t)x) {
        /* an integer below 2^53 (zero too): its digits and ".0", as repr (decimal exponent < 16) */
        if (bits >> 63)
            p[len++] = '-';
        len += put_uint((uint64_t)(x < 0 ? -x : x), p + len);
        p[len++] = '.';
        p[len++] = '0';
        return len;
    }
    if (exponent == 0 || exponent == 0x7ff)
        return 0;                      /* subnormal, inf, nan */
    if (!shortest(mantissa, exponent, &digits, &exp10))
        return 0;
    n = put_uint(digits, d);
    decpt = n + exp10;
    if (bits >> 63)
        p[len++] = '-';
    if (decpt <= -4 || decpt > 16) {
        p[len++] = d[0];
        if (n > 1) {
            p[len++] = '.';
            memcpy(p + len, d + 1, (size_t)(n - 1));
            len += n - 1;
        }
        e = decpt - 1;
        p[len++] = 'e';
        p[len++] = e < 0 ? '-' : '+';
        e = e < 0 ? -e : e;
        if (e >= 100)
            p[len++] = (char)('0' + e / 100);
        p[len++] = (char)('0' + e / 10 % 10);
        p[len++] = (char)('0' + e % 10);
    } else if (decpt <= 0) {
        p[len++] = '0';
        p[len++] = '.';
        for (i = 0; i < -decpt; ++i)
            p[len++] = '0';
        memcpy(p + len, d, (size_t)n);
        len += n;
    } else if (decpt < n) {
        memcpy(p + len, d, (size_t)decpt);
        len += decpt;
        p[len++] = '.';
        memcpy(p + len, d + decpt, (size_t)(n - decpt));
        len += n - decpt;
    } else {
        memcpy(p + len, d, (size_t)n);
        len += n;
        for (i = 0; i < decpt - n; ++i)
            p[len++] = '0';
        p[len++] = '.';
        p[len++] = '0';
    }
    return len;
}

/* An integral value of an integer column as str(int) writes it; 0: not settled here. */
static int repr_int(double x, char *p)
{
    int len = 0;
    if (!(x > -9007199254740992.0 && x < 9007199254740992.0) || x != (double)(int64_t)x)
        return 0;
    if (x < 0) {
        p[len++] = '-';
        x = -x;
    }
    return len + put_uint((uint64_t)x, p + len);
}

/* n values (row-major, `cols` a row) into CELL-byte cells and their lengths (0: for the caller);
 * returns how many were left to the caller. */
long logfmt_cells(const double *x, long n, long cols, const uint8_t *is_int, char *cells, uint8_t *len)
{
    long i, left = 0;
    for (i = 0; i < n; ++i) {
        char *p = cells + i * CELL;
        int k = is_int[i % cols] ? repr_int(x[i], p) : repr_double(x[i], p);
        len[i] = (uint8_t)k;
        left += k == 0;
    }
    return left;
}

/* The cells as lines: comma-separated, each row ended by a newline; returns the bytes written
 * (out holds at least rows * cols * (CELL + 1)). */
long logfmt_join(const char *cells, const uint8_t *len, long rows, long cols, char *out)
{
    long r, c, at = 0;
    for (r = 0; r < rows; ++r)
        for (c = 0; c < cols; ++c) {
            long i = r * cols + c;
            memcpy(out + at, cells + i * CELL, len[i]);
            at += len[i];
            out[at++] = c + 1 < cols ? ',' : '\n';
        }
    return at;
}
