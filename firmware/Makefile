# The rover board's firmware: AVR build, size gate and the host library of the
# unit tests. Plain make, no Arduino IDE: the Arduino AVR core and Wire are
# compiled from /usr/share/arduino into the build directory.
#
#   make [mega]            build/mega/rover.elf and .hex (differential frame)
#   make mega FRAME=ackermann
#                          build/mega-ackermann/rover.elf and .hex
#   make size              flash and RAM of the Mega build, checked against its budget
#                          (tools/size_gate.py: <= 50 % of the flash, <= 50 % of the RAM)
#   make host              build/host/librover_host_{differential,ackermann}.so
#   make clean
#
# The MAVLink headers are generated into build/mavlink by tools/gen_mavlink.py
# (pymavlink's mavgen, from the common.xml inside the installed pymavlink).

PYTHON ?= python3
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
BUILD ?= build
FRAME ?= differential
BOARD ?= mega

AVR_CC := avr-gcc
AVR_CXX := avr-g++
AVR_AR := avr-gcc-ar
AVR_OBJCOPY := avr-objcopy
AVR_SIZE := avr-size
HOST_CXX ?= g++

MAVLINK_DIR := $(BUILD)/mavlink
MAVLINK_STAMP := $(MAVLINK_DIR)/rover_msg_entries.h

SOURCES := $(wildcard src/*.cpp)
HEADERS := $(wildcard src/*.h)

ifeq ($(FRAME),ackermann)
  FRAME_FLAGS := -DROVER_FRAME_ACKERMANN
  FRAME_SUFFIX := -ackermann
else ifeq ($(FRAME),differential)
  FRAME_FLAGS :=
  FRAME_SUFFIX :=
else
  $(error FRAME must be differential or ackermann, not $(FRAME))
endif

# ---- the board ----------------------------------------------------------------
ifeq ($(BOARD),mega)
  MCU := atmega2560
  VARIANT := mega
  BOARD_DEFINE := ARDUINO_AVR_MEGA2560
  # A bigger receive ring than the core's 64 B: a burst of commands while the
  # loop reads the IMU never overflows it.
  BOARD_FLAGS := -DSERIAL_RX_BUFFER_SIZE=128
else
  $(error BOARD must be mega (the Uno is not supported: PROTOCOL.md's wiring needs the Mega))
endif

OUT := $(BUILD)/$(BOARD)$(FRAME_SUFFIX)
CORE_DIR := $(ARDUINO_DIR)/cores/arduino
WIRE_DIR := $(ARDUINO_DIR)/libraries/Wire/src

DEFINES := -mmcu=$(MCU) -DF_CPU=16000000L -DARDUINO=10807 -D$(BOARD_DEFINE) -DARDUINO_ARCH_AVR \
  -DDECIMAL_DIG=__DECIMAL_DIG__ $(BOARD_FLAGS)
INCLUDES := -I$(CORE_DIR) -I$(ARDUINO_DIR)/variants/$(VARIANT) -I$(WIRE_DIR) -I$(WIRE_DIR)/utility
AVR_CFLAGS := -c -g -Os -w -std=gnu11 -ffunction-sections -fdata-sections -MMD -flto \
  -fno-fat-lto-objects $(DEFINES) $(INCLUDES)
AVR_CXXFLAGS_CORE := -c -g -Os -w -std=gnu++11 -fpermissive -fno-exceptions -ffunction-sections \
  -fdata-sections -fno-threadsafe-statics -Wno-error=narrowing -MMD -flto $(DEFINES) $(INCLUDES)
# Our own sources: warnings on; the generated MAVLink headers are system headers.
AVR_CXXFLAGS := -c -g -Os -Wall -Wextra -std=gnu++11 -fno-exceptions -ffunction-sections \
  -fdata-sections -fno-threadsafe-statics -MMD -flto $(DEFINES) $(FRAME_FLAGS) $(INCLUDES) \
  -Isrc -isystem $(MAVLINK_DIR)
AVR_ASFLAGS := -c -g -x assembler-with-cpp -flto -MMD $(DEFINES) $(INCLUDES)
AVR_LDFLAGS := -w -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections -mmcu=$(MCU)

CORE_C := $(wildcard $(CORE_DIR)/*.c)
CORE_CXX := $(wildcard $(CORE_DIR)/*.cpp)
CORE_S := $(wildcard $(CORE_DIR)/*.S)
CORE_OBJS := $(patsubst $(CORE_DIR)/%,$(OUT)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S)) \
  $(OUT)/core/Wire.cpp.o $(OUT)/core/twi.c.o
FW_OBJS := $(patsubst src/%.cpp,$(OUT)/src/%.o,$(SOURCES))

.PHONY: all mega host size clean
.DEFAULT_GOAL := mega
all: mega

mega: $(OUT)/rover.hex

$(MAVLINK_STAMP): tools/gen_mavlink.py
	$(PYTHON) tools/gen_mavlink.py $(MAVLINK_DIR)

$(OUT)/core/%.c.o: $(CORE_DIR)/%.c
	@mkdir -p $(@D)
	$(AVR_CC) $(AVR_CFLAGS) $< -o $@

$(OUT)/core/%.cpp.o: $(CORE_DIR)/%.cpp
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_CXXFLAGS_CORE) $< -o $@

$(OUT)/core/%.S.o: $(CORE_DIR)/%.S
	@mkdir -p $(@D)
	$(AVR_CC) $(AVR_ASFLAGS) $< -o $@

$(OUT)/core/Wire.cpp.o: $(WIRE_DIR)/Wire.cpp
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_CXXFLAGS_CORE) $< -o $@

$(OUT)/core/twi.c.o: $(WIRE_DIR)/utility/twi.c
	@mkdir -p $(@D)
	$(AVR_CC) $(AVR_CFLAGS) $< -o $@

$(OUT)/src/%.o: src/%.cpp $(MAVLINK_STAMP)
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_CXXFLAGS) $< -o $@

# The core goes into an archive, as the IDE does, so that only what is used is
# linked (HardwareSerial2.cpp and 3 would otherwise bring their buffers and ISRs).
$(OUT)/core.a: $(CORE_OBJS)
	rm -f $@
	$(AVR_AR) rcs $@ $(CORE_OBJS)

$(OUT)/rover.elf: $(FW_OBJS) $(OUT)/core.a
	$(AVR_CC) $(AVR_LDFLAGS) -o $@ $(FW_OBJS) $(OUT)/core.a -lm

$(OUT)/rover.hex: $(OUT)/rover.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@
	$(AVR_SIZE) -C --mcu=$(MCU) $<

size: $(OUT)/rover.hex
	$(AVR_SIZE) -C --mcu=$(MCU) $(OUT)/rover.elf
	$(PYTHON) tools/size_gate.py --board $(BOARD) $(OUT)/rover.elf

# ---- the host library of the unit tests -----------------------------------------
HOST_DIR ?= $(BUILD)/host
HOST_SOURCES := $(SOURCES) $(wildcard host/*.cpp)
HOST_HEADERS := $(HEADERS) $(wildcard host/*.h) $(wildcard host/avr/*.h)
HOST_CXXFLAGS := -std=c++17 -O1 -g -fPIC -shared -Wall -Wextra -fno-exceptions \
  -fsanitize=undefined -fno-sanitize-recover=undefined \
  -ffp-contract=off -DSERIAL_RX_BUFFER_SIZE=128 -Ihost -Isrc -isystem $(MAVLINK_DIR)

host: $(HOST_DIR)/librover_host_differential.so $(HOST_DIR)/librover_host_ackermann.so

$(HOST_DIR)/librover_host_differential.so: $(HOST_SOURCES) $(HOST_HEADERS) $(MAVLINK_STAMP)
	@mkdir -p $(@D)
	$(HOST_CXX) $(HOST_CXXFLAGS) -o $@.tmp $(HOST_SOURCES) && mv $@.tmp $@

$(HOST_DIR)/librover_host_ackermann.so: $(HOST_SOURCES) $(HOST_HEADERS) $(MAVLINK_STAMP)
	@mkdir -p $(@D)
	$(HOST_CXX) $(HOST_CXXFLAGS) -DROVER_FRAME_ACKERMANN -o $@.tmp $(HOST_SOURCES) && mv $@.tmp $@

clean:
	rm -rf $(BUILD)

-include $(wildcard $(OUT)/core/*.d) $(wildcard $(OUT)/src/*.d)
