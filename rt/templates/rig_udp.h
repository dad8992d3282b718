/* Client side of the rig UDP protocol (rt/protocol.py documents the layout).
 *
 * Every packet starts with the 20-byte header, little-endian, struct format "<4sHHIq":
 *   magic "SMPC", version (1), type, sequence number, sender's CLOCK_MONOTONIC time [ns].
 * Types and payloads (offsets after the header):
 *   1 HELLO  client->server  "<dd"   theta0 [rad], duration [s] (0: until BYE)      36 bytes
 *   2 MEAS   server->client  "<IdddI" ack (seq of the last command applied), t_rig [s],
 *                                     theta [rad], w_tip [m], flags                 52 bytes
 *   3 CMD    client->server  "<dII"  u [N m], seq of the measurement answered, flags 36 bytes
 *   4 BYE    either way      (none)                                                 20 bytes
 */
#ifndef RIG_UDP_H
#define RIG_UDP_H

#include <stdint.h>

#define RIG_MAGIC "SMPC"
#define RIG_VERSION 1
#define RIG_HELLO 1
#define RIG_MEAS 2
#define RIG_CMD 3
#define RIG_BYE 4
#define RIG_HEADER_SIZE 20
#define RIG_HELLO_SIZE 36
#define RIG_MEAS_SIZE 52
#define RIG_CMD_SIZE 36
#define RIG_BYE_SIZE 20

typedef struct {
    uint32_t seq;
    int64_t t_send_ns;
    uint32_t ack;
    double t_rig;
    double theta;
    double w_tip;
    uint32_t flags;
} rig_meas_t;

int64_t rig_now_ns(void);
/* UDP socket connected to host:port; returns fd or -1 */
int rig_open(const char *host, int port);
int rig_send_hello(int fd, uint32_t seq, double theta0, double duration);
int rig_send_cmd(int fd, uint32_t seq, double u, uint32_t meas_seq, uint32_t flags);
int rig_send_bye(int fd, uint32_t seq);
/* Wait until deadline_ns (CLOCK_MONOTONIC) for measurements; keeps the newest one with
 * seq > after_seq. Returns 1 when one was received, 0 on timeout, -1 on error. */
int rig_recv_meas(int fd, uint32_t after_seq, int64_t deadline_ns, rig_meas_t *m);
void rig_close(int fd);

#endif
