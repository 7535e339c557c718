/* make TABLES=flash (the default): no table is moved; they stay in .rodata, in flash. */
