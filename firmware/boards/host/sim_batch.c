/* sim_batch.c: the native closed loop as a batch process (host only): the whole reference in on
 * stdin, one fixed-size record per control period out on stdout, no framing and no lockstep: each
 * period one hemsmc_sim_period of the generated plant (hemsmc_plant.c).
 *
 * stdin : scheme u8 (0 paper, 1 sampled), eps0 f64, periods u32, then per period eps_ref f64,
 *         eps_ref_dot f64 (the reference at the update time), all little-endian.
 * stdout: per period HEMSMC_BATCH_RECORD(P) bytes, P = HEMSMC_CONTROL_PERIOD: the layout of
 *         host/link/wire.py BATCH_RECORD, rendered into protocol_wire.h (host/engines.py reads it by the same).
 * Tables: built with HEMSMC_TABLES_LOADED (host/build.py's sim build), the core's arrays, start code and
 * the law's gains are read from the file named by the first argument (gen/hemsmc_tables.bin, codegen.render.tables_blob)
 * before anything else, so one compiled core serves every config that differs in them only.
 * Exit status: 0 all periods done; 2 bad or short input (or a tables file missing, short or long); 3 a
 * period was rejected (its record has status 1 and is the last one written). */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "hemsmc_plant.h"
#include "protocol_wire.h"
#ifdef HEMSMC_TABLES_LOADED
#include "hemsmc_tables.h"

hemsmc_real hemsmc_maps[HEMSMC_MAPS_SIZE];
hemsmc_real hemsmc_consts[HEMSMC_CONSTS_SIZE];
int16_t hemsmc_ei_offset[HEMSMC_N_EI];
hemsmc_real hemsmc_init_plus[HEMSMC_N_NODES];
hemsmc_real hemsmc_init_minus[HEMSMC_N_NODES];
uint16_t hemsmc_start_code;
hemsmc_real HEMSMC_LAMBDA, HEMSMC_ETA, HEMSMC_E_MAX, HEMSMC_DISTURBANCE_GAIN;
#if HEMSMC_LAW == HEMSMC_LAW_PI || HEMSMC_LAW == HEMSMC_LAW_FEEDFORWARD || HEMSMC_LAW == HEMSMC_LAW_PI_FEEDFORWARD
hemsmc_real HEMSMC_KP, HEMSMC_KI_T, HEMSMC_KD_T, HEMSMC_D_POLE;
#define BASELINE_GAINS 1
#endif

static int take(void *p, size_t n, FILE *f)
{
    return fread(p, n, 1, f) == 1;
}

/* 1 when `path` holds exactly the arrays of hemsmc_tables.h, the start code and the law's gains, in
 * codegen.render.tables_blob's order (little-endian hosts) */
static int load_tables(const char *path)
{
    FILE *f = fopen(path, "rb");
    int ok;
    if (!f)
        return 0;
    ok = take(hemsmc_maps, sizeof hemsmc_maps, f) && take(hemsmc_consts, sizeof hemsmc_consts, f) &&
         take(hemsmc_ei_offset, sizeof hemsmc_ei_offset, f) && take(hemsmc_init_plus, sizeof hemsmc_init_plus, f) &&
         take(hemsmc_init_minus, sizeof hemsmc_init_minus, f) &&
         take(&hemsmc_start_code, sizeof hemsmc_start_code, f) && take(&HEMSMC_LAMBDA, sizeof HEMSMC_LAMBDA, f) &&
         take(&HEMSMC_ETA, sizeof HEMSMC_ETA, f) && take(&HEMSMC_E_MAX, sizeof HEMSMC_E_MAX, f) &&
         take(&HEMSMC_DISTURBANCE_GAIN, sizeof HEMSMC_DISTURBANCE_GAIN, f);
#ifdef BASELINE_GAINS
    ok = ok && take(&HEMSMC_KP, sizeof HEMSMC_KP, f) && take(&HEMSMC_KI_T, sizeof HEMSMC_KI_T, f) &&
         take(&HEMSMC_KD_T, sizeof HEMSMC_KD_T, f) && take(&HEMSMC_D_POLE, sizeof HEMSMC_D_POLE, f);
#endif
    ok = ok && fgetc(f) == EOF;
    fclose(f);
    return ok;
}
#endif

static hemsmc_sim sim;
static hemsmc_period res;
static unsigned char record[HEMSMC_BATCH_RECORD(HEMSMC_CONTROL_PERIOD)];

static unsigned long micros(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (unsigned long)ts.tv_sec * 1000000ul + (unsigned long)ts.tv_nsec / 1000ul;
}

static void put_u16(unsigned char *p, unsigned v)
{
    p[0] = (unsigned char)(v & 0xffu);
    p[1] = (unsigned char)((v >> 8) & 0xffu);
}

static void put_u32(unsigned char *p, unsigned long v)
{
    put_u16(p, (unsigned)(v & 0xffffu));
    put_u16(p + 2, (unsigned)((v >> 16) & 0xffffu));
}

static void put_f64(unsigned char *p, double v)
{
    memcpy(p, &v, 8);                 /* little-endian hosts */
}

static int read_exact(void *buf, size_t n)
{
    return fread(buf, 1, n, stdin) == n;
}

int main(int argc, char **argv)
{
    unsigned char head[13];
    unsigned long k, periods;
    double eps0, ref[2];
#ifdef HEMSMC_TABLES_LOADED
    if (argc != 2 || !load_tables(argv[1])) {
        fprintf(stderr, "%s: the core's tables: %s is missing or not this build's (hemsmc_tables.bin)\n", argv[0],
                argc > 1 ? argv[1] : "no file named");
        return 2;
    }
#else
    (void)argc;
    (void)argv;
#endif
    if (!read_exact(head, sizeof head) || head[0] > 1)
        return 2;
    memcpy(&eps0, head + 1, 8);
    periods = (unsigned long)head[9] | (unsigned long)head[10] << 8 | (unsigned long)head[11] << 16 |
              (unsigned long)head[12] << 24;
    hemsmc_sim_init(&sim, head[0], eps0);
    for (k = 0; k < periods; ++k) {
        unsigned long t0, dt;
        int i, status;
        if (!read_exact(ref, sizeof ref))
            return 2;
        t0 = micros();
        status = hemsmc_sim_period(&sim, ref[0], ref[1], &res) == HEMSMC_OK ? 0 : 1;
        dt = micros() - t0;
        record[HEMSMC_BATCH_AT_STATUS] = (unsigned char)status;
        record[HEMSMC_BATCH_AT_EVALUATIONS] = res.out.evaluations;
        record[HEMSMC_BATCH_AT_CYCLE] = res.cycle;
        record[HEMSMC_BATCH_AT_CAP] = res.cap;
        put_u16(record + HEMSMC_BATCH_AT_CODE, res.out.code);
        put_u16(record + HEMSMC_BATCH_AT_ITERATIONS, res.iterations);
        put_u32(record + HEMSMC_BATCH_AT_MICROS, dt);
        put_u32(record + HEMSMC_BATCH_AT_PAD, 0);
        put_f64(record + HEMSMC_BATCH_AT_FIELD, (double)res.out.field);
        put_f64(record + HEMSMC_BATCH_AT_U, (double)res.out.u);
        put_f64(record + HEMSMC_BATCH_AT_S, (double)res.out.s);
        put_f64(record + HEMSMC_BATCH_AT_EPS_MAT_EST, (double)res.out.eps_mat_est);
        put_f64(record + HEMSMC_BATCH_AT_RESIDUAL_KEPT, res.residual_kept);
        for (i = 0; i < HEMSMC_CONTROL_PERIOD; ++i) {
            put_f64(record + HEMSMC_BATCH_AT_EPS(HEMSMC_CONTROL_PERIOD) + 8 * i, res.eps[i]);
            put_f64(record + HEMSMC_BATCH_AT_EPS_MAT(HEMSMC_CONTROL_PERIOD) + 8 * i, res.eps_mat[i]);
        }
        fwrite(record, 1, sizeof record, stdout);
        if (status) {
            fflush(stdout);
            return 3;
        }
    }
    return fflush(stdout) == 0 ? 0 : 2;
}
