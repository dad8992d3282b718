#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include "rig_udp.h"
#ifdef RIG_HAVE_OPENSSL
#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>
#endif

#if defined(__BYTE_ORDER__) && (__BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__)
#error "rig_udp.c packs little-endian packets with memcpy: port it for a big-endian host"
#endif

int64_t rig_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

int rig_auth_available(void)
{
#ifdef RIG_HAVE_OPENSSL
    return 1;
#else
    return 0;
#endif
}

int rig_hmac_sha256(const unsigned char *key, size_t key_len, const unsigned char *data, size_t n, unsigned char out[32])
{
#ifdef RIG_HAVE_OPENSSL
    unsigned int len = 0;
    if (key_len > RIG_MAX_KEY || !HMAC(EVP_sha256(), key, (int)key_len, data, n, out, &len) || len != 32) return -1;
    return 0;
#else
    (void)key; (void)key_len; (void)data; (void)n; (void)out;
    return -1;
#endif
}

static int tag_equal(const unsigned char *a, const unsigned char *b)
{
#ifdef RIG_HAVE_OPENSSL
    return CRYPTO_memcmp(a, b, RIG_TAG_SIZE) == 0;
#else
    (void)a; (void)b;
    return 0;
#endif
}

static size_t payload_size(int version, int type)
{
    switch (type) {
    case RIG_HELLO: return version == 1 ? 16 : 24;
    case RIG_MEAS: return 32;
    case RIG_CMD: return 16;
    case RIG_BYE: return 0;
    case RIG_WELCOME: return version == 1 ? 0 : 24;
    case RIG_REFUSE: return version == 1 ? 0 : 12;
    default: return 0;
    }
}

static int known_type(int version, int type)
{
    return type >= RIG_HELLO && type <= (version == 1 ? RIG_BYE : RIG_REFUSE);
}

/* the payload at q (little-endian, no padding) to / from the packet's fields */
static void put_payload(unsigned char *q, const rig_packet_t *p, int version)
{
    switch (p->type) {
    case RIG_HELLO:
        memcpy(q, &p->theta0, 8); memcpy(q + 8, &p->duration, 8);
        if (version == 2) memcpy(q + 16, &p->nonce, 8);
        break;
    case RIG_MEAS:
        memcpy(q, &p->ack, 4); memcpy(q + 4, &p->t_rig, 8); memcpy(q + 12, &p->theta, 8);
        memcpy(q + 20, &p->w_tip, 8); memcpy(q + 28, &p->flags, 4);
        break;
    case RIG_CMD:
        memcpy(q, &p->u, 8); memcpy(q + 8, &p->meas_seq, 4); memcpy(q + 12, &p->flags, 4);
        break;
    case RIG_WELCOME:
        memcpy(q, &p->nonce, 8); memcpy(q + 8, &p->Ts, 8); memcpy(q + 16, &p->u_max, 8);
        break;
    case RIG_REFUSE:
        memcpy(q, &p->nonce, 8); memcpy(q + 8, &p->reason, 4);
        break;
    default: break;
    }
}

static void get_payload(const unsigned char *q, rig_packet_t *p, int version)
{
    switch (p->type) {
    case RIG_HELLO:
        memcpy(&p->theta0, q, 8); memcpy(&p->duration, q + 8, 8);
        if (version == 2) memcpy(&p->nonce, q + 16, 8);
        break;
    case RIG_MEAS:
        memcpy(&p->ack, q, 4); memcpy(&p->t_rig, q + 4, 8); memcpy(&p->theta, q + 12, 8);
        memcpy(&p->w_tip, q + 20, 8); memcpy(&p->flags, q + 28, 4);
        break;
    case RIG_CMD:
        memcpy(&p->u, q, 8); memcpy(&p->meas_seq, q + 8, 4); memcpy(&p->flags, q + 12, 4);
        break;
    case RIG_WELCOME:
        memcpy(&p->nonce, q, 8); memcpy(&p->Ts, q + 8, 8); memcpy(&p->u_max, q + 16, 8);
        break;
    case RIG_REFUSE:
        memcpy(&p->nonce, q, 8); memcpy(&p->reason, q + 8, 4);
        break;
    default: break;
    }
}

size_t rig_encode(const rig_packet_t *p, const unsigned char *key, size_t key_len, unsigned char *out)
{
    if (!known_type(2, p->type)) return 0;
    uint16_t ver = RIG_VERSION;
    uint8_t type = p->type, hflags = key ? RIG_FLAG_TAGGED : 0;
    memcpy(out, RIG_MAGIC, 4);
    memcpy(out + 4, &ver, 2);
    out[6] = type;
    out[7] = hflags;
    memcpy(out + 8, &p->session, 8);
    memcpy(out + 16, &p->seq, 4);
    memcpy(out + 20, &p->t_send_ns, 8);
    put_payload(out + RIG_HEADER_SIZE, p, 2);
    size_t n = RIG_HEADER_SIZE + payload_size(2, p->type);
    if (!key) return n;
    unsigned char md[32];
    if (rig_hmac_sha256(key, key_len, out, n, md) != 0) return 0;
    memcpy(out + n, md, RIG_TAG_SIZE);
    return n + RIG_TAG_SIZE;
}

static int decode_v1(const unsigned char *buf, size_t n, rig_packet_t *p)
{
    uint16_t type;
    memcpy(&type, buf + 6, 2);
    if (!known_type(1, type) || n != 20 + payload_size(1, type)) return RIG_E_MALFORMED;
    p->version = 1;
    p->type = (uint8_t)type;
    memcpy(&p->seq, buf + 8, 4);
    memcpy(&p->t_send_ns, buf + 12, 8);
    get_payload(buf + 20, p, 1);
    return RIG_E_VERSION;
}

int rig_decode(const unsigned char *buf, size_t n, const unsigned char *key, size_t key_len, rig_packet_t *p)
{
    uint16_t ver;
    memset(p, 0, sizeof(*p));
    if (n < 20 || memcmp(buf, RIG_MAGIC, 4) != 0) return RIG_E_MALFORMED;
    memcpy(&ver, buf + 4, 2);
    if (ver == 1) return decode_v1(buf, n, p);
    if (ver != RIG_VERSION || n < RIG_HEADER_SIZE) return RIG_E_MALFORMED;
    uint8_t type = buf[6], hflags = buf[7];
    int tagged = hflags & RIG_FLAG_TAGGED;
    size_t body = RIG_HEADER_SIZE + payload_size(2, type);
    if (!known_type(2, type) || (hflags & ~RIG_FLAG_TAGGED) || n != body + (tagged ? RIG_TAG_SIZE : 0))
        return RIG_E_MALFORMED;
    p->version = ver;
    p->type = type;
    p->hflags = hflags;
    memcpy(&p->session, buf + 8, 8);
    memcpy(&p->seq, buf + 16, 4);
    memcpy(&p->t_send_ns, buf + 20, 8);
    get_payload(buf + RIG_HEADER_SIZE, p, 2);
    if (!key) return tagged ? RIG_E_UNEXPECTED_TAG : RIG_OK;
    if (!tagged) return RIG_E_UNTAGGED;
    unsigned char md[32];
    if (rig_hmac_sha256(key, key_len, buf, body, md) != 0) return RIG_E_TAG;
    return tag_equal(md, buf + body) ? RIG_OK : RIG_E_TAG;
}

const char *rig_reason(uint32_t code)
{
    switch (code) {
    case RIG_REFUSE_BUSY: return "busy: another client's session is live";
    case RIG_REFUSE_VERSION: return "version: protocol version 1: this rig speaks version 2";
    case RIG_REFUSE_THETA0: return "theta0: theta0 not finite or outside the rig's travel";
    case RIG_REFUSE_DURATION: return "duration: duration not finite or negative";
    case RIG_REFUSE_AUTH: return "auth: authentication mismatch: one side has a key (--key-file), the other none";
    default: return "unknown reason";
    }
}

int rig_open(rig_link_t *l, const char *host, int port)
{
    memset(l, 0, sizeof(*l));
    l->fd = -1;
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0) return -1;
    struct sockaddr_in a;
    memset(&a, 0, sizeof(a));
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, host, &a.sin_addr) != 1 || connect(fd, (struct sockaddr *)&a, sizeof(a)) != 0) {
        close(fd);
        return -1;
    }
    l->fd = fd;
    return 0;
}

int rig_set_key_file(rig_link_t *l, const char *path)
{
    if (!rig_auth_available()) return -2;
    FILE *f = fopen(path, "rb");
    if (!f) return -1;
    unsigned char buf[RIG_MAX_KEY + 64];
    size_t n = fread(buf, 1, sizeof(buf), f);
    int more = fgetc(f) != EOF;
    fclose(f);
    while (n > 0 && (buf[n - 1] == ' ' || buf[n - 1] == '\t' || buf[n - 1] == '\r' || buf[n - 1] == '\n')) --n;
    if (more || n < RIG_MIN_KEY || n > RIG_MAX_KEY) {
        memset(buf, 0, sizeof(buf));
        return -1;
    }
    memcpy(l->key, buf, n);
    memset(buf, 0, sizeof(buf));
    l->key_len = n;
    l->keyed = 1;
    return 0;
}

static int send_packet(rig_link_t *l, rig_packet_t *p)
{
    unsigned char buf[RIG_MAX_PACKET];
    p->seq = ++l->seq;
    p->t_send_ns = rig_now_ns();
    size_t n = rig_encode(p, l->keyed ? l->key : NULL, l->key_len, buf);
    if (n == 0) return -1;
    return send(l->fd, buf, n, 0) == (ssize_t)n ? 0 : -1;
}

static uint64_t random_nonce(void)
{
    uint64_t v = 0;
    int fd = open("/dev/urandom", O_RDONLY);
    if (fd >= 0) {
        if (read(fd, &v, sizeof(v)) != (ssize_t)sizeof(v)) v = 0;
        close(fd);
    }
    if (v == 0) v = (uint64_t)rig_now_ns() ^ 0x9e3779b97f4a7c15ULL; /* no /dev/urandom: unique, not secret */
    return v;
}

static int send_hello(rig_link_t *l, double theta0, double duration)
{
    rig_packet_t p;
    memset(&p, 0, sizeof(p));
    p.type = RIG_HELLO;
    p.theta0 = theta0;
    p.duration = duration;
    p.nonce = random_nonce();
    l->nonces[l->n_nonces++ % RIG_NONCES] = p.nonce;
    return send_packet(l, &p);
}

int rig_send_cmd(rig_link_t *l, double u, uint32_t meas_seq, uint32_t flags)
{
    rig_packet_t p;
    memset(&p, 0, sizeof(p));
    p.type = RIG_CMD;
    p.session = l->session;
    p.u = u;
    p.meas_seq = meas_seq;
    p.flags = flags;
    return send_packet(l, &p);
}

int rig_send_bye(rig_link_t *l)
{
    rig_packet_t p;
    memset(&p, 0, sizeof(p));
    p.type = RIG_BYE;
    p.session = l->session;
    return send_packet(l, &p);
}

static int our_nonce(const rig_link_t *l, uint64_t nonce)
{
    int n = l->n_nonces < RIG_NONCES ? l->n_nonces : RIG_NONCES;
    for (int i = 0; i < n; ++i)
        if (l->nonces[i] == nonce) return 1;
    return 0;
}

static void drop(rig_link_t *l, int r, const rig_packet_t *p)
{
    switch (r) {
    case RIG_E_MALFORMED: l->dropped.malformed++; break;
    case RIG_E_VERSION: l->dropped.version++; break;
    case RIG_E_UNTAGGED: l->dropped.untagged++; break;
    case RIG_E_UNEXPECTED_TAG: l->dropped.unexpected_tag++; break;
    case RIG_E_TAG: l->dropped.tag++; break;
    default:
        if (p->type == RIG_MEAS && p->session != l->session) l->dropped.session++;
        else if (p->type == RIG_MEAS) l->dropped.replayed++;
        else l->dropped.type++;
    }
}

/* one queued datagram decoded: 1 (r, p set), 0 none queued, -1 error */
static int next_packet(rig_link_t *l, int *r, rig_packet_t *p)
{
    unsigned char buf[RIG_MAX_PACKET + 32];
    for (;;) {
        ssize_t n = recv(l->fd, buf, sizeof(buf), MSG_DONTWAIT);
        if (n < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK) return 0;
            if (errno == EINTR) continue;
            if (errno == ECONNREFUSED) return 0; /* server not (yet/anymore) there */
            return -1;
        }
        *r = rig_decode(buf, (size_t)n, l->keyed ? l->key : NULL, l->key_len, p);
        return 1;
    }
}

static int wait_readable(int fd, int64_t deadline_ns)
{
    int64_t now = rig_now_ns();
    if (now >= deadline_ns) return 0;
    int ms = (int)((deadline_ns - now + 999999) / 1000000);
    struct pollfd pf = {fd, POLLIN, 0};
    int r = poll(&pf, 1, ms);
    return (r < 0 && errno != EINTR) ? -1 : 1;
}

/* until deadline: the WELCOME answering the latest HELLO (the server restarts the session on each newer one)
 * or a REFUSE answering any of ours: 1 welcomed, 0 none, -1 error, -2 refused */
static int handshake(rig_link_t *l, int64_t deadline_ns)
{
    rig_packet_t p;
    int r, got;
    for (;;) {
        while ((got = next_packet(l, &r, &p)) == 1) {
            /* an auth refusal cannot be authenticated by the side without the key */
            if (p.type == RIG_REFUSE && our_nonce(l, p.nonce) && (r == RIG_OK || p.reason == RIG_REFUSE_AUTH)) {
                l->refused = p.reason;
                return -2;
            }
            if (r == RIG_OK && p.type == RIG_WELCOME && p.nonce == l->nonces[(l->n_nonces - 1) % RIG_NONCES]) {
                l->session = p.session;
                l->Ts = p.Ts;
                l->u_max = p.u_max;
                return 1;
            }
            drop(l, r, &p);
        }
        if (got < 0) return -1;
        int w = wait_readable(l->fd, deadline_ns);
        if (w <= 0) return w;
    }
}

int rig_start(rig_link_t *l, double theta0, double duration, int64_t timeout_ns, rig_meas_t *m)
{
    const int64_t t_end = rig_now_ns() + timeout_ns;
    l->session = 0;
    l->refused = 0;
    while (rig_now_ns() < t_end) {
        int64_t t_try = rig_now_ns() + 100000000LL;
        if (t_try > t_end) t_try = t_end;
        if (l->session == 0) {
            send_hello(l, theta0, duration);
            int h = handshake(l, t_try);
            if (h < 0) return h;
        }
        if (l->session != 0) {
            int g = rig_recv_meas(l, 0, t_try, m);
            if (g != 0) return g;
        }
    }
    return 0;
}

int rig_recv_meas(rig_link_t *l, uint32_t after_seq, int64_t deadline_ns, rig_meas_t *m)
{
    int got = 0, r, n;
    rig_packet_t p;
    for (;;) {
        /* drain whatever is queued without waiting */
        while ((n = next_packet(l, &r, &p)) == 1) {
            if (r != RIG_OK || p.type != RIG_MEAS || p.session != l->session || p.seq <= after_seq) {
                drop(l, r, &p);
                continue;
            }
            if (!got || p.seq > m->seq) {
                m->seq = p.seq;
                m->t_send_ns = p.t_send_ns;
                m->ack = p.ack;
                m->t_rig = p.t_rig;
                m->theta = p.theta;
                m->w_tip = p.w_tip;
                m->flags = p.flags;
                got = 1;
            }
        }
        if (n < 0) return -1;
        if (got) return 1;
        int w = wait_readable(l->fd, deadline_ns);
        if (w < 0) return -1;
        if (w == 0) return 0;
    }
}

void rig_close(rig_link_t *l)
{
    if (l->fd >= 0) close(l->fd);
    l->fd = -1;
    memset(l->key, 0, sizeof(l->key));
    l->keyed = 0;
}
