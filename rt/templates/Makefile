# Generated bundle of the offline-tightened SMPC (rt/codegen.py).
#   make          -> smpc_rt (real-time loop over UDP) and libsmpc_ctrl.so (ctypes, rt/binding.py)
#   make bench    -> ./smpc_rt --bench 20000
CC ?= gcc
CFLAGS ?= -O2 -Wall -Wextra -Werror -std=c11 -D_POSIX_C_SOURCE=200809L
LIBSRC = problem_data.c smpc_qp.c smpc_ctrl.c smpc_batch.c
HDR = problem_data.h smpc_qp.h smpc_ctrl.h smpc_batch.h rig_udp.h

all: smpc_rt libsmpc_ctrl.so

smpc_rt: main.c rig_udp.c $(LIBSRC) $(HDR)
	$(CC) $(CFLAGS) -o $@ main.c rig_udp.c $(LIBSRC) -lm

libsmpc_ctrl.so: $(LIBSRC) $(HDR)
	$(CC) $(CFLAGS) -fPIC -shared -o $@ $(LIBSRC) -lm

bench: smpc_rt
	./smpc_rt --bench 20000

clean:
	rm -f smpc_rt libsmpc_ctrl.so

.PHONY: all bench clean
