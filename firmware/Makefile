# hallnb-fw: build the sketch for an Arduino Uno/Nano (ATmega328P, 16 MHz) with avr-gcc against
# the Arduino AVR core and Wire as Debian ships them (gcc-avr, avr-libc, arduino-core-avr),
# flash it with avrdude, and build the emulated board (simavr, libsimavr-dev, libelf-dev).
#
#   make                          build/hallnb_fw.elf and .hex
#   make flash PORT=/dev/ttyACM0  upload through the bootloader (Uno: 115200, old Nano: 57600)
#   make emulator                 build/hallemu, the emulated board (firmware/emulator/)
#   make BUILD=build/fast DEFS="-DHALLNB_RATE_HZ=300 -DHALLNB_BAUD=1000000"
#                                 a variant with other compile-time settings (see README.md)
#   make SKETCH=emulator/checks/checks.ino BUILD=build/checks
#                                 another sketch (the model's sequence checks)
#
# Flags follow the core's platform.txt (1.8.7) and boards.txt (uno); Debian's core expects a
# newer avr-gcc than its 5.4, hence -DDECIMAL_DIG=__DECIMAL_DIG__ for C++.

ARDUINO_AVR ?= /usr/share/arduino/hardware/arduino/avr
MCU         ?= atmega328p
F_CPU       ?= 16000000L
SKETCH      ?= hallnb_fw/hallnb_fw.ino
BUILD       ?= build
DEFS        ?=
PORT        ?= /dev/ttyACM0
UPLOAD_BAUD ?= 115200
PROGRAMMER  ?= arduino

CC      = avr-gcc
CXX     = avr-g++
AR      = avr-gcc-ar
OBJCOPY = avr-objcopy
SIZE    = avr-size

CORE_DIR = $(ARDUINO_AVR)/cores/arduino
VARIANT  = $(ARDUINO_AVR)/variants/standard
WIRE_DIR = $(ARDUINO_AVR)/libraries/Wire/src
INCLUDES = -I$(CORE_DIR) -I$(VARIANT) -I$(WIRE_DIR) -I$(WIRE_DIR)/utility
TARGET   = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR
WARN     = -Wall

CFLAGS   = -c -g -Os $(WARN) -std=gnu11 -ffunction-sections -fdata-sections -MMD -flto \
           -fno-fat-lto-objects $(TARGET) $(INCLUDES)
CXXFLAGS = -c -g -Os $(WARN) -std=gnu++11 -fpermissive -fno-exceptions -ffunction-sections \
           -fdata-sections -fno-threadsafe-statics -Wno-error=narrowing -MMD -flto \
           -DDECIMAL_DIG=__DECIMAL_DIG__ $(TARGET) $(INCLUDES)
ASFLAGS  = -c -g -x assembler-with-cpp -flto -MMD $(TARGET) $(INCLUDES)
LDFLAGS  = $(WARN) -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections -mmcu=$(MCU)

# The core and Wire do not depend on DEFS: one build of them serves every variant.
CORE_BUILD = build/core
CORE_C   = $(wildcard $(CORE_DIR)/*.c) $(WIRE_DIR)/utility/twi.c
CORE_CPP = $(wildcard $(CORE_DIR)/*.cpp) $(WIRE_DIR)/Wire.cpp
CORE_S   = $(wildcard $(CORE_DIR)/*.S)
CORE_OBJ = $(addprefix $(CORE_BUILD)/,$(notdir $(CORE_C:.c=.c.o) $(CORE_CPP:.cpp=.cpp.o) \
           $(CORE_S:.S=.S.o)))
CORE_LIB = $(CORE_BUILD)/core.a

NAME     = $(basename $(notdir $(SKETCH)))
SKETCH_DIR = $(dir $(SKETCH))
ELF      = $(BUILD)/$(NAME).elf
HEX      = $(BUILD)/$(NAME).hex

SIMAVR_CFLAGS = $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
EMU_SRC  = emulator/hallemu.c emulator/mlx90393_model.c
EMU_HDR  = emulator/mlx90393_model.h
EMU      = build/hallemu

.PHONY: all flash emulator size clean
all: $(HEX) size

vpath %.c $(CORE_DIR) $(WIRE_DIR)/utility
vpath %.cpp $(CORE_DIR) $(WIRE_DIR)
vpath %.S $(CORE_DIR)

$(CORE_BUILD)/%.c.o: %.c
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) $< -o $@
$(CORE_BUILD)/%.cpp.o: %.cpp
	@mkdir -p $(@D)
	$(CXX) $(CXXFLAGS) $< -o $@
$(CORE_BUILD)/%.S.o: %.S
	@mkdir -p $(@D)
	$(CC) $(ASFLAGS) $< -o $@
$(CORE_LIB): $(CORE_OBJ)
	$(AR) rcs $@ $^

# The IDE's sketch step: the .ino as C++ with Arduino.h first (the sketch declares its
# functions before use, so no prototypes are generated).
$(BUILD)/$(NAME).ino.cpp: $(SKETCH) $(wildcard $(SKETCH_DIR)*.h) Makefile
	@mkdir -p $(@D)
	printf '#include <Arduino.h>\n#line 1 "%s"\n' "$(abspath $(SKETCH))" > $@
	cat $(SKETCH) >> $@
# DEFS changed since the last build of this BUILD folder: rebuild the sketch.
DEFS_STAMP = $(BUILD)/defs.stamp
$(shell mkdir -p $(BUILD) && (echo '$(DEFS)' | cmp -s - $(DEFS_STAMP) || echo '$(DEFS)' > $(DEFS_STAMP)))
$(BUILD)/$(NAME).ino.o: $(BUILD)/$(NAME).ino.cpp $(DEFS_STAMP)
	$(CXX) $(CXXFLAGS) -I$(SKETCH_DIR) $(DEFS) $< -o $@
$(ELF): $(BUILD)/$(NAME).ino.o $(CORE_LIB)
	$(CC) $(LDFLAGS) -o $@ $< $(CORE_LIB) -L$(BUILD) -lm
$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(ELF)
	$(SIZE) -C --mcu=$(MCU) $(ELF) 2>/dev/null || $(SIZE) $(ELF)

flash: $(HEX)
	avrdude -p$(MCU) -c$(PROGRAMMER) -P$(PORT) -b$(UPLOAD_BAUD) -D -Uflash:w:$(HEX):i

emulator: $(EMU)
$(EMU): $(EMU_SRC) $(EMU_HDR) Makefile
	@mkdir -p $(@D)
	cc -std=gnu11 -O2 -Wall -Wextra $(SIMAVR_CFLAGS) -o $@ $(EMU_SRC) -lsimavr -lelf -lm

clean:
	rm -rf build

-include $(wildcard $(CORE_BUILD)/*.d $(BUILD)/*.d)
