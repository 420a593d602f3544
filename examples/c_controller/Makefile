# Build the closed-loop C simulation against an exported actor:
#   make DDRIVE_C=path/to/export/c
DDRIVE_C ?= ../../artifacts/export/c
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -O2 -D_DEFAULT_SOURCE
CONTROLLER ?= controller

$(CONTROLLER): main.c $(DDRIVE_C)/ddrive_actor.c $(DDRIVE_C)/ddrive_actor.h
	$(CC) $(CFLAGS) -I$(DDRIVE_C) -o $@ main.c $(DDRIVE_C)/ddrive_actor.c -lm

clean:
	rm -f $(CONTROLLER)

.PHONY: clean
