# Sync-board firmware: portable core + Teensy 3.2 hardware layer + POSIX host layer.
#
#   make test       build and run the core's unit tests (host g++)
#   make emulator   build build/syncboard-emulator (the board on UDP loopback)
#   make cross      compile core + Teensy 3.2 layer for Cortex-M4 with arm-none-eabi-g++ into
#                   build/cross/libsyncboard_teensy32.a (objects only: linking needs the
#                   Teensyduino start-up code and linker script, which are not vendored here)
#   make all        test + emulator
#   make clean

CXX ?= g++
ARM_CXX ?= arm-none-eabi-g++
ARM_AR ?= arm-none-eabi-ar
ARM_SIZE ?= arm-none-eabi-size

BUILD := build
HOST_FLAGS := -std=c++17 -O2 -Wall -Wextra -Wpedantic -Werror -MMD -MP
CROSS_FLAGS := -std=c++17 -mcpu=cortex-m4 -mthumb -Os -ffreestanding -fno-exceptions -fno-rtti \
               -fno-threadsafe-statics -ffunction-sections -fdata-sections \
               -Wall -Wextra -Werror -MMD -MP -DF_CPU=72000000 -DF_BUS=36000000

CORE_SRC := core/crc32.cpp core/protocol.cpp core/stim300.cpp core/sync_board.cpp core/w5500.cpp
HOST_SRC := host/posix_udp.cpp host/emulator.cpp
TEST_SRC := tests/test_main.cpp tests/test_protocol.cpp tests/test_sync_board.cpp tests/test_w5500.cpp
TEENSY_SRC := hw/teensy32/teensy32_hal.cpp hw/teensy32/teensy32_main.cpp

CORE_OBJ := $(CORE_SRC:%.cpp=$(BUILD)/host/%.o)
HOST_OBJ := $(HOST_SRC:%.cpp=$(BUILD)/host/%.o)
TEST_OBJ := $(TEST_SRC:%.cpp=$(BUILD)/host/%.o)
CROSS_OBJ := $(CORE_SRC:%.cpp=$(BUILD)/cross/%.o) $(TEENSY_SRC:%.cpp=$(BUILD)/cross/%.o)

TEST_BIN := $(BUILD)/syncboard-tests
EMU_BIN := $(BUILD)/syncboard-emulator
CROSS_LIB := $(BUILD)/cross/libsyncboard_teensy32.a

.PHONY: all test emulator cross clean

all: test emulator

test: $(TEST_BIN)
	./$(TEST_BIN)

emulator: $(EMU_BIN)

cross: $(CROSS_LIB)
	$(ARM_SIZE) -t $(CROSS_OBJ)

$(TEST_BIN): $(TEST_OBJ) $(CORE_OBJ)
	$(CXX) $(HOST_FLAGS) -o $@ $^

$(EMU_BIN): $(HOST_OBJ) $(CORE_OBJ)
	$(CXX) $(HOST_FLAGS) -o $@ $^

$(BUILD)/host/core/%.o: core/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(HOST_FLAGS) -Icore -c -o $@ $<

$(BUILD)/host/host/%.o: host/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(HOST_FLAGS) -Icore -Ihost -c -o $@ $<

$(BUILD)/host/tests/%.o: tests/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(HOST_FLAGS) -Icore -Itests -c -o $@ $<

$(BUILD)/cross/core/%.o: core/%.cpp
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(CROSS_FLAGS) -Icore -c -o $@ $<

$(BUILD)/cross/hw/teensy32/%.o: hw/teensy32/%.cpp
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(CROSS_FLAGS) -Icore -Ihw/teensy32 -c -o $@ $<

$(CROSS_LIB): $(CROSS_OBJ)
	rm -f $@
	$(ARM_AR) rcs $@ $^

clean:
	rm -rf $(BUILD)

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
