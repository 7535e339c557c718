/* make TABLES=ram: the tables that every control update reads (the period maps, the nodes'
 * weighted affine terms, the field of each DAC code) go to SRAM, copied from flash by Reset_Handler. */
*(.rodata.hemsmc_maps .rodata.hemsmc_consts .rodata.hemsmc_dac_field)
