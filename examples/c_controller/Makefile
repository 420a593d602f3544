# Build the closed-loop C simulation against an exported actor:
#   ddrive export RUN --format c && make -C examples/c_controller DDRIVE_C=$PWD/artifacts/exports/RUN/c
ifeq ($(DDRIVE_C)$(filter clean,$(MAKECMDGOALS)),)
$(error give DDRIVE_C=<the export's c folder>, e.g. DDRIVE_C=$$PWD/artifacts/exports/<run_id>/c)
endif
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -O2 -D_DEFAULT_SOURCE
CONTROLLER ?= controller

$(CONTROLLER): main.c $(DDRIVE_C)/ddrive_actor.c $(DDRIVE_C)/ddrive_actor.h
	$(CC) $(CFLAGS) -I$(DDRIVE_C) -o $@ main.c $(DDRIVE_C)/ddrive_actor.c -lm

clean:
	rm -f $(CONTROLLER)

.PHONY: clean
