# Firmware ELF for QEMU's mps2-an386 machine:
#   make [SRCS="app.c ..."] [INC="dir ..."] [OUT=build] [NAME=hemsmc] [EXTRA_CFLAGS=...]
# SRCS are the sources besides the board's own (default: the echo self-test);
# INC the include directories they need (firmware/, for hal.h, is always there).

BOARD := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
FIRMWARE := $(abspath $(BOARD)/../..)

SRCS ?= $(BOARD)/echo_test.c
INC ?=
EXTRA_CFLAGS ?=
OUT ?= build
NAME ?= hemsmc

CC := arm-none-eabi-gcc
SIZE := arm-none-eabi-size

ARCH := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
CFLAGS := $(ARCH) -O2 -std=c99 -pedantic -Wall -Wextra -Werror \
          -ffunction-sections -fdata-sections \
          -I$(FIRMWARE) $(addprefix -I,$(INC)) $(EXTRA_CFLAGS)
# Own start-up code, newlib-nano for libc/libm; nosys only stubs syscalls
# should something pull one in (nothing here does).
LDFLAGS := -nostartfiles --specs=nano.specs --specs=nosys.specs \
           -T$(BOARD)/link.ld -Wl,--gc-sections -Wl,-Map=$(OUT)/$(NAME).map
LDLIBS := -lm

ELF := $(OUT)/$(NAME).elf
ALL_SRCS := $(BOARD)/startup.c $(BOARD)/board.c $(FIRMWARE)/txq.c $(SRCS)
HEADERS := $(FIRMWARE)/hal.h $(FIRMWARE)/txq.h $(wildcard $(addsuffix /*.h,$(INC)))

.PHONY: all clean
all: $(ELF)

# One compiler call for all sources: the firmware is small, and objects of
# equally named sources from different directories cannot collide.
$(ELF): $(ALL_SRCS) $(HEADERS) $(BOARD)/link.ld $(BOARD)/Makefile
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(ALL_SRCS) $(LDLIBS)
	$(SIZE) $@

clean:
	rm -f $(ELF) $(OUT)/$(NAME).map
