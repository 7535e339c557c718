// A C++ program that links the generated C core and plant: the headers' extern "C" guards give the
// C names (a missing guard is an undefined, mangled symbol at link time). Prints the version stamp,
// the config hash and the code of one update, and the strain the plant answers with.
#include <cstdio>

#include "hemsmc_core.h"
#include "hemsmc_plant.h"

static hemsmc_workspace ws;

int main()
{
    hemsmc_init(&ws);
    hemsmc_input in;
    in.eps = 3e-4;
    in.eps_ref = 3.1e-4;
    in.eps_ref_dot = 0;
    hemsmc_output out;
    const int status = hemsmc_update(&ws, &in, 1, &out);
    std::printf("%s %s %d %u %.9g\n", HEMSMC_GENERATOR_VERSION, HEMSMC_CONFIG_HASH, status, (unsigned)out.code,
                (double)hemsmc_code_field(out.code));
    return status == HEMSMC_OK ? 0 : 1;
}
