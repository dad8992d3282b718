# Generated bundle of the offline-tightened SMPC (rt/codegen.py).
#   make          -> smpc_rt (real-time loop over UDP) and libsmpc_ctrl.so (ctypes, rt/binding.py)
#   make bench    -> ./smpc_rt --bench 20000
# The rig protocol's authentication (smpc_rt --key-file: HMAC-SHA256 tags) needs OpenSSL's libcrypto
# (openssl/hmac.h, -lcrypto); without it smpc_rt is built unauthenticated and says so here.
CC ?= gcc
CFLAGS ?= -O2 -Wall -Wextra -Werror -std=c11 -D_POSIX_C_SOURCE=200809L
LIBSRC = problem_data.c smpc_qp.c smpc_ctrl.c smpc_batch.c
HDR = problem_data.h smpc_qp.h smpc_ctrl.h smpc_batch.h rig_udp.h
OPENSSL_PROBE = int main(void){unsigned char m[32];unsigned int n;return !HMAC(EVP_sha256(),"k",1,(const unsigned char*)"",0,m,&n);}
HAVE_OPENSSL := $(shell echo '$(OPENSSL_PROBE)' | $(CC) -include openssl/hmac.h -x c - -o /dev/null -lcrypto >/dev/null 2>&1 && echo yes || echo no)
ifeq ($(HAVE_OPENSSL),yes)
AUTH_CFLAGS = -DRIG_HAVE_OPENSSL
AUTH_LIBS = -lcrypto
$(info rig_udp: OpenSSL libcrypto found: authentication (smpc_rt --key-file) available)
else
AUTH_CFLAGS =
AUTH_LIBS =
$(info rig_udp: OpenSSL libcrypto NOT found (openssl/hmac.h, -lcrypto): smpc_rt is built WITHOUT authentication, --key-file is refused)
endif

all: smpc_rt libsmpc_ctrl.so

smpc_rt: main.c rig_udp.c $(LIBSRC) $(HDR)
	$(CC) $(CFLAGS) $(AUTH_CFLAGS) -o $@ main.c rig_udp.c $(LIBSRC) -lm $(AUTH_LIBS)

libsmpc_ctrl.so: $(LIBSRC) $(HDR)
	$(CC) $(CFLAGS) -fPIC -shared -o $@ $(LIBSRC) -lm

bench: smpc_rt
	./smpc_rt --bench 20000

clean:
	rm -f smpc_rt libsmpc_ctrl.so

.PHONY: all bench clean
