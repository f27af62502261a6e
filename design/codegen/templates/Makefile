# Build the law $name: `make` gives ./main (CSV replay) and lib$name.so;
# `make check` replays example_inputs.csv and compares with expected_outputs.csv.
# Override on the command line, e.g. `make CC=arm-none-eabi-gcc CFLAGS="-O2 -std=c99"`.
CC = $compiler
CFLAGS = $cflags
LDLIBS = -lm

.PHONY: all check clean
all: main lib$name.so

main: main.c $name.c $name.h
	$$(CC) $$(CFLAGS) -o $$@ main.c $name.c $$(LDLIBS)

lib$name.so: $name.c $name.h
	$$(CC) $$(CFLAGS) -fPIC -shared -o $$@ $name.c $$(LDLIBS)

$check_rules
clean:
	rm -f main lib$name.so check_outputs outputs.csv
