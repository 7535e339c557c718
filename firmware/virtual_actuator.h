/* The virtual actuator of a board without hardware (QEMU, the host build): a plant simulated on the
 * target that serves hemsmc_hal_strain_read in a real-time run. A board that has one compiles with
 * HEMSMC_VIRTUAL_ACTUATOR and defines these; it steps its plant one control period at a time, with
 * the code the DAC holds, in its control-timer interrupt after hemsmc_control_tick() (the period that
 * begins; the next tick reads its end), and measures that apart: the plant's cost is never counted
 * as the controller's. */
#ifndef HEMSMC_VIRTUAL_ACTUATOR_H
#define HEMSMC_VIRTUAL_ACTUATOR_H

#include <stdint.h>

#include "hemsmc_config.h"

/* Back to the poled initial state, eps = eps_d(0), which the first tick reads. */
void hemsmc_va_reset(void);
/* Material strain of the plant at the end of the last period it was stepped (for telemetry). */
hemsmc_real hemsmc_va_eps_mat(void);
/* Largest cost of one plant period since the reset, in hemsmc_hal_ticks() ticks. */
uint32_t hemsmc_va_ticks_max(void);

#endif
