# The firmware-in-the-loop harness (host C against Debian's libsimavr) and its AVR test
# program. Outputs go to firmware/build/sim/. Needs: gcc, libsimavr-dev (simavr 1.6),
# and for the test program gcc-avr + avr-libc.
#
#   make -C firmware/sim            # harness and test program
#   make -C firmware/sim harness    # the harness alone

SIM_DIR := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
BUILD ?= $(abspath $(SIM_DIR)/../build/sim)

CC ?= cc
SIMAVR_CFLAGS ?= $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
CFLAGS ?= -O2 -g
WARN := -std=c99 -Wall -Wextra -Werror -Wno-unused-parameter
LDLIBS := -lsimavr

AVR_CC ?= avr-gcc
AVR_CFLAGS := -mmcu=atmega2560 -DF_CPU=16000000UL -Os -std=c99 -Wall -Wextra -Werror

HARNESS := $(BUILD)/rover-harness
TESTPROG := $(BUILD)/testprog.elf

.PHONY: all harness testprog clean
all: harness testprog
harness: $(HARNESS)
testprog: $(TESTPROG)

$(HARNESS): $(SIM_DIR)harness.c $(SIM_DIR)Makefile
	@mkdir -p $(BUILD)
	$(CC) $(WARN) $(CFLAGS) $(SIMAVR_CFLAGS) -o $@ $< $(LDLIBS)

$(TESTPROG): $(SIM_DIR)testprog/testprog.c $(SIM_DIR)Makefile
	@mkdir -p $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) -o $@ $<

clean:
	rm -f $(HARNESS) $(TESTPROG)
