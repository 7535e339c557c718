/* Test driver: the generated core and plant behind a line protocol on stdin/stdout.
 *   plant E         -> eps_mat after one plant step at field E (V/m)
 *   core CODE       -> eps_mat after one control period of the core's model at CODE
 *   update EPS REF REFDOT COMMIT -> code field u s eps_mat_est evaluations (or "rejected")
 * Numbers are printed with 17 significant digits. */
#include <stdio.h>
#include <string.h>

#include "hemsmc_plant.h"

static hemsmc_plant plant;
static hemsmc_workspace ws;

int main(void)
{
    char cmd[16];
    hemsmc_plant_init(&plant, 0.0);
    hemsmc_init(&ws);
    while (scanf("%15s", cmd) == 1) {
        if (strcmp(cmd, "plant") == 0) {
            double E;
            if (scanf("%lf", &E) != 1)
                return 2;
            printf("%.17g\n", hemsmc_plant_forward(&plant, E));
        } else if (strcmp(cmd, "core") == 0) {
            unsigned code;
            if (scanf("%u", &code) != 1)
                return 2;
            printf("%.17g\n", (double)hemsmc_advance(&ws, (uint16_t)code));
        } else if (strcmp(cmd, "update") == 0) {
            double eps, ref, ref_dot;
            int commit;
            hemsmc_input in;
            hemsmc_output out;
            if (scanf("%lf %lf %lf %d", &eps, &ref, &ref_dot, &commit) != 4)
                return 2;
            in.eps = (hemsmc_real)eps;
            in.eps_ref = (hemsmc_real)ref;
            in.eps_ref_dot = (hemsmc_real)ref_dot;
            if (hemsmc_update(&ws, &in, commit, &out) != HEMSMC_OK)
                printf("rejected\n");
            else
                printf("%u %.17g %.17g %.17g %.17g %u\n", out.code, (double)out.field, (double)out.u,
                       (double)out.s, (double)out.eps_mat_est, out.evaluations);
        } else {
            return 2;
        }
        fflush(stdout);
    }
    return 0;
}
