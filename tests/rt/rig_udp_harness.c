/* Test harness of the bundle's rig_udp.c (tests/rt/test_rig_udp_c.py), one job per input line on stdin:
 *   hmac KEYHEX DATAHEX         -> the full HMAC-SHA256, hex
 *   pkt KEYHEX|- PACKETHEX      -> "R HEX": rig_decode's result R (RIG_OK, RIG_E_*) with the key (or none),
 *                                  and the decoded fields re-encoded by rig_encode with the same key
 *                                  ("-" when the layout did not decode as version 2)
 *   client KEYFILE|- PORT N     -> the client against 127.0.0.1:PORT: "start R SESSION" (rig_start's result),
 *                                  then N x "meas R SEQ THETA" (rig_recv_meas, 300 ms each), then
 *                                  "dropped malformed version untagged unexpected_tag tag session replayed type"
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

static int client(const char *key_file, int port, int n)
{
    static rig_link_t l;
    rig_meas_t m;
    if (rig_open(&l, "127.0.0.1", port) != 0) return 2;
    if (strcmp(key_file, "-") && rig_set_key_file(&l, key_file) != 0) return 3;
    int r = rig_start(&l, 0.25, 0.0, 2000000000LL, &m);
    printf("start %d %llu\n", r, (unsigned long long)l.session);
    fflush(stdout); /* the test sends the next packets when it has read this line */
    uint32_t last = r == 1 ? m.seq : 0;
    for (int i = 0; i < n; ++i) {
        r = rig_recv_meas(&l, last, rig_now_ns() + 300000000LL, &m);
        printf("meas %d %u %.17g\n", r, r == 1 ? m.seq : 0u, r == 1 ? m.theta : 0.0);
        if (r == 1) last = m.seq;
    }
    const rig_dropped_t *d = &l.dropped;
    printf("dropped %u %u %u %u %u %u %u %u\n", d->malformed, d->version, d->untagged, d->unexpected_tag, d->tag,
           d->session, d->replayed, d->type);
    fflush(stdout);
    rig_close(&l);
    return 0;
}

int main(void)
{
    static char line[8192], a[4096], b[4096], job[16];
    static unsigned char key[RIG_MAX_KEY], data[2048], out[RIG_MAX_PACKET];
    while (fgets(line, sizeof(line), stdin)) {
        int port, count;
        if (sscanf(line, "client %4095s %d %d", a, &port, &count) == 3) {
            int rc = client(a, port, count);
            if (rc) return rc;
            continue;
        }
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
