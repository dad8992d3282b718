/* Test harness of the bundle's rig_udp.c (tests/rt/test_rig_udp_c.py), one job per input line on stdin:
 *   hmac KEYHEX DATAHEX         -> the full HMAC-SHA256, hex
 *   pkt KEYHEX|- PACKETHEX      -> "R HEX": rig_decode's result R (RIG_OK, RIG_E_*) with the key (or none),
 *                                  and the decoded fields re-encoded by rig_encode with the same key
 *                                  ("-" when the layout did not decode as version 2)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "rig_udp.h"

static size_t unhex(const char *s, unsigned char *out, size_t cap)
{
    size_t n = strlen(s) / 2;
    if (n > cap) return (size_t)-1;
    for (size_t i = 0; i < n; ++i) {
        unsigned v;
        if (sscanf(s + 2 * i, "%2x", &v) != 1) return (size_t)-1;
        out[i] = (unsigned char)v;
    }
    return n;
}

static void put_hex(const unsigned char *p, size_t n)
{
    for (size_t i = 0; i < n; ++i) printf("%02x", p[i]);
}

int main(void)
{
    static char line[8192], a[4096], b[4096], job[16];
    static unsigned char key[RIG_MAX_KEY], data[2048], out[RIG_MAX_PACKET];
    while (fgets(line, sizeof(line), stdin)) {
        if (sscanf(line, "%15s %4095s %4095s", job, a, b) != 3) { fprintf(stderr, "bad line\n"); return 2; }
        int keyed = strcmp(a, "-") != 0;
        size_t kn = keyed ? unhex(a, key, sizeof(key)) : 0;
        size_t dn = strcmp(b, "-") ? unhex(b, data, sizeof(data)) : 0;
        if (kn == (size_t)-1 || dn == (size_t)-1) { fprintf(stderr, "bad hex\n"); return 2; }
        if (!strcmp(job, "hmac")) {
            unsigned char md[32];
            if (rig_hmac_sha256(key, kn, data, dn, md) != 0) { fprintf(stderr, "no HMAC\n"); return 3; }
            put_hex(md, 32);
            printf("\n");
            continue;
        }
        rig_packet_t p;
        int r = rig_decode(data, dn, keyed ? key : NULL, kn, &p);
        printf("%d ", r);
        size_t n = (p.version == 2) ? rig_encode(&p, keyed ? key : NULL, kn, out) : 0;
        if (n) put_hex(out, n);
        else printf("-");
        printf("\n");
    }
    return 0;
}
