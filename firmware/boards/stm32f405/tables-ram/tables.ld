/* make TABLES=ram: the tables that every control update reads (the period maps, the quadrature
 * weights, the field of each DAC code) go to SRAM, copied from flash by Reset_Handler. */
*(.rodata.hemsmc_maps .rodata.hemsmc_weight .rodata.hemsmc_dac_field)
