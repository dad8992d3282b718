#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include "rig_udp.h"

#if defined(__BYTE_ORDER__) && (__BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__)
#error "rig_udp.c packs little-endian packets with memcpy: port it for a big-endian host"
#endif

int64_t rig_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void header(unsigned char *p, uint16_t type, uint32_t seq)
{
    uint16_t ver = RIG_VERSION;
    int64_t t = rig_now_ns();
    memcpy(p, RIG_MAGIC, 4);
    memcpy(p + 4, &ver, 2);
    memcpy(p + 6, &type, 2);
    memcpy(p + 8, &seq, 4);
    memcpy(p + 12, &t, 8);
}

int rig_open(const char *host, int port)
{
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
    return fd;
}

int rig_send_hello(int fd, uint32_t seq, double theta0, double duration)
{
    unsigned char p[RIG_HELLO_SIZE];
    header(p, RIG_HELLO, seq);
    memcpy(p + 20, &theta0, 8);
    memcpy(p + 28, &duration, 8);
    return send(fd, p, sizeof(p), 0) == (ssize_t)sizeof(p) ? 0 : -1;
}

int rig_send_cmd(int fd, uint32_t seq, double u, uint32_t meas_seq, uint32_t flags)
{
    unsigned char p[RIG_CMD_SIZE];
    header(p, RIG_CMD, seq);
    memcpy(p + 20, &u, 8);
    memcpy(p + 28, &meas_seq, 4);
    memcpy(p + 32, &flags, 4);
    return send(fd, p, sizeof(p), 0) == (ssize_t)sizeof(p) ? 0 : -1;
}

int rig_send_bye(int fd, uint32_t seq)
{
    unsigned char p[RIG_BYE_SIZE];
    header(p, RIG_BYE, seq);
    return send(fd, p, sizeof(p), 0) == (ssize_t)sizeof(p) ? 0 : -1;
}

static int parse_meas(const unsigned char *p, ssize_t n, rig_meas_t *m)
{
    uint16_t ver, type;
    if (n != RIG_MEAS_SIZE || memcmp(p, RIG_MAGIC, 4) != 0) return 0;
    memcpy(&ver, p + 4, 2);
    memcpy(&type, p + 6, 2);
    if (ver != RIG_VERSION || type != RIG_MEAS) return 0;
    memcpy(&m->seq, p + 8, 4);
    memcpy(&m->t_send_ns, p + 12, 8);
    memcpy(&m->ack, p + 20, 4);
    memcpy(&m->t_rig, p + 24, 8);
    memcpy(&m->theta, p + 32, 8);
    memcpy(&m->w_tip, p + 40, 8);
    memcpy(&m->flags, p + 48, 4);
    return 1;
}

int rig_recv_meas(int fd, uint32_t after_seq, int64_t deadline_ns, rig_meas_t *m)
{
    int got = 0;
    unsigned char buf[128];
    rig_meas_t tmp;
    for (;;) {
        /* drain whatever is queued without waiting */
        for (;;) {
            ssize_t n = recv(fd, buf, sizeof(buf), MSG_DONTWAIT);
            if (n < 0) {
                if (errno == EAGAIN || errno == EWOULDBLOCK) break;
                if (errno == EINTR) continue;
                if (errno == ECONNREFUSED) break; /* server not (yet/anymore) there */
                return -1;
            }
            if (parse_meas(buf, n, &tmp) && tmp.seq > after_seq && (!got || tmp.seq > m->seq)) {
                *m = tmp;
                got = 1;
            }
        }
        if (got) return 1;
        int64_t now = rig_now_ns();
        if (now >= deadline_ns) return 0;
        int ms = (int)((deadline_ns - now + 999999) / 1000000);
        struct pollfd pf = {fd, POLLIN, 0};
        int r = poll(&pf, 1, ms);
        if (r < 0 && errno != EINTR) return -1;
        if (r == 0 && rig_now_ns() >= deadline_ns) return 0;
    }
}

void rig_close(int fd) { close(fd); }
