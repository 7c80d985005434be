# The reference firmware: host libraries, the emulator's shared library, the Cortex-M4 build,
# and the fuzz harness. `make` builds the host libraries into build/.
CC ?= cc
ARM_CC ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
WARN = -std=c99 -Wall -Wextra -Werror -pedantic
# The core also builds clean of implicit conversions and of float promoted to double.
STRICT = $(WARN) -Wshadow -Wconversion -Wdouble-promotion
CORE = cohesive_link.c cohesive_fw.c
BUILD ?= build

.PHONY: all static shared m4 size fuzz clean

all: static shared

$(BUILD):
	mkdir -p $(BUILD)

# Host static library of the core and the main loop (link it with your hal.h implementation).
static: $(BUILD)/libcohesive.a
$(BUILD)/libcohesive.a: $(CORE) cohesive_run.c *.h | $(BUILD)
	$(CC) $(STRICT) -O2 -c cohesive_link.c -o $(BUILD)/cohesive_link.o
	$(CC) $(STRICT) -O2 -c cohesive_fw.c -o $(BUILD)/cohesive_fw.o
	$(CC) $(STRICT) -O2 -c cohesive_run.c -o $(BUILD)/cohesive_run.o
	ar rcs $@ $(BUILD)/cohesive_link.o $(BUILD)/cohesive_fw.o $(BUILD)/cohesive_run.o

# The emulator's shared library: the same command cohesive.twin.emulation.native_build runs on
# first use (it caches its own copy in ~/.cache/cohesive/firmware/).
shared: $(BUILD)/libcohesive_fw.so
$(BUILD)/libcohesive_fw.so: $(CORE) cohesive_sil.c *.h | $(BUILD)
	$(CC) $(STRICT) -O2 -fPIC -shared -o $@ $(CORE) cohesive_sil.c -lm

# The core for a Cortex-M4F, warnings as errors; `make size` prints its flash and RAM.
M4 = -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os -fno-math-errno \
     -ffunction-sections -fdata-sections -fcallgraph-info=su
m4: $(BUILD)/m4/libcohesive.a
$(BUILD)/m4/libcohesive.a: $(CORE) cohesive_run.c *.h
	mkdir -p $(BUILD)/m4
	$(ARM_CC) $(STRICT) $(M4) -c cohesive_link.c -o $(BUILD)/m4/cohesive_link.o
	$(ARM_CC) $(STRICT) $(M4) -c cohesive_fw.c -o $(BUILD)/m4/cohesive_fw.o
	$(ARM_CC) $(STRICT) $(M4) -c cohesive_run.c -o $(BUILD)/m4/cohesive_run.o
	arm-none-eabi-ar rcs $@ $(BUILD)/m4/cohesive_link.o $(BUILD)/m4/cohesive_fw.o \
	  $(BUILD)/m4/cohesive_run.o

size: m4
	$(ARM_SIZE) -t $(BUILD)/m4/cohesive_link.o $(BUILD)/m4/cohesive_fw.o \
	  $(BUILD)/m4/cohesive_run.o

# The decoder and the core under AddressSanitizer and UBSan (tests/test_firmware_fuzz.py runs it).
fuzz: $(BUILD)/fuzz
$(BUILD)/fuzz: tests/fuzz.c $(CORE) *.h | $(BUILD)
	$(CC) $(WARN) -O1 -g -I. -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -o $@ tests/fuzz.c $(CORE) -lm

clean:
	rm -rf $(BUILD)
