/* Client side of the rig UDP protocol, version 2 (rt/protocol.py documents the layout and the rules).
 *
 * Every packet starts with the 28-byte header, little-endian, struct format "<4sHBBQIq":
 *   magic "SMPC", version (2), type, flags (bit 0: a 16-byte tag follows the payload), session id
 *   (chosen by the server, 0 in HELLO and REFUSE), sequence number, sender's CLOCK_MONOTONIC time [ns].
 * Types and payloads (after the header; size untagged / tagged):
 *   1 HELLO    client->server  "<ddQ"   theta0 [rad], duration [s] (0: until BYE), nonce    52 / 68
 *   2 MEAS     server->client  "<IdddI" ack, t_rig [s], theta [rad], w_tip [m], flags       60 / 76
 *   3 CMD      client->server  "<dII"   u [N m], seq of the measurement answered, flags    44 / 60
 *   4 BYE      client->server  (none)                                                      28 / 44
 *   5 WELCOME  server->client  "<Qdd"   nonce of the HELLO, Ts [s], u_max [N m]            52 / 68
 *   6 REFUSE   server->client  "<QI"    nonce of the HELLO, reason (RIG_REFUSE_*)          40 / 56
 * Tag: HMAC-SHA256(key, header + payload), first 16 bytes, with OpenSSL's libcrypto when the build
 * found it (RIG_HAVE_OPENSSL; rig_auth_available()), else authentication is unavailable.
 * Version 1 (20-byte header "<4sHHIq", no session, no tag) is decoded and reported as RIG_E_VERSION.
 */
#ifndef RIG_UDP_H
#define RIG_UDP_H

#include <stddef.h>
#include <stdint.h>

#define RIG_MAGIC "SMPC"
#define RIG_VERSION 2
#define RIG_HELLO 1
#define RIG_MEAS 2
#define RIG_CMD 3
#define RIG_BYE 4
#define RIG_WELCOME 5
#define RIG_REFUSE 6
#define RIG_HEADER_SIZE 28
#define RIG_TAG_SIZE 16
#define RIG_FLAG_TAGGED 1
#define RIG_MAX_PACKET 96
#define RIG_MIN_KEY 16
#define RIG_MAX_KEY 1024
#define RIG_NONCES 32

/* REFUSE reasons */
#define RIG_REFUSE_BUSY 1
#define RIG_REFUSE_VERSION 2
#define RIG_REFUSE_THETA0 3
#define RIG_REFUSE_DURATION 4
#define RIG_REFUSE_AUTH 5

/* rig_decode results (rt.protocol.Parsed.reason) */
#define RIG_OK 0
#define RIG_E_MALFORMED 1
#define RIG_E_VERSION 2
#define RIG_E_UNTAGGED 3
#define RIG_E_UNEXPECTED_TAG 4
#define RIG_E_TAG 5

/* one packet of any type (the fields of other types are 0) */
typedef struct {
    uint16_t version;
    uint8_t type, hflags;
    uint64_t session;
    uint32_t seq;
    int64_t t_send_ns;
    double theta0, duration;      /* HELLO */
    uint64_t nonce;               /* HELLO, WELCOME, REFUSE */
    uint32_t ack;                 /* MEAS */
    double t_rig, theta, w_tip;   /* MEAS */
    uint32_t flags;               /* MEAS, CMD */
    double u;                     /* CMD */
    uint32_t meas_seq;            /* CMD */
    double Ts, u_max;             /* WELCOME */
    uint32_t reason;              /* REFUSE */
} rig_packet_t;

typedef struct {
    uint32_t seq;
    int64_t t_send_ns;
    uint32_t ack;
    double t_rig;
    double theta;
    double w_tip;
    uint32_t flags;
} rig_meas_t;

/* packets ignored by the client, by reason */
typedef struct {
    uint32_t malformed, version, untagged, unexpected_tag, tag, session, replayed, type;
} rig_dropped_t;

typedef struct {
    int fd;
    int keyed;
    size_t key_len;
    unsigned char key[RIG_MAX_KEY];
    uint64_t session;             /* from WELCOME (0: none yet) */
    uint32_t seq;                 /* last sequence number sent */
    uint32_t refused;             /* reason of a REFUSE (0: none) */
    double Ts, u_max;             /* from WELCOME */
    uint64_t nonces[RIG_NONCES];
    int n_nonces;
    rig_dropped_t dropped;
} rig_link_t;

int64_t rig_now_ns(void);
/* 1 when built with OpenSSL (tags available), else 0 */
int rig_auth_available(void);
/* HMAC-SHA256 (32 bytes) of data; 0, or -1 without OpenSSL */
int rig_hmac_sha256(const unsigned char *key, size_t key_len, const unsigned char *data, size_t n, unsigned char out[32]);
/* packet bytes into out (RIG_MAX_PACKET), tagged when key != NULL; returns the size, 0 on failure */
size_t rig_encode(const rig_packet_t *p, const unsigned char *key, size_t key_len, unsigned char *out);
/* decode and check (tag verified in constant time when key != NULL); returns RIG_OK or RIG_E_* (p filled
 * whenever the layout decoded, also for RIG_E_VERSION / RIG_E_TAG / RIG_E_UNTAGGED / RIG_E_UNEXPECTED_TAG) */
int rig_decode(const unsigned char *buf, size_t n, const unsigned char *key, size_t key_len, rig_packet_t *p);
/* "busy: ..." text of a REFUSE reason */
const char *rig_reason(uint32_t code);

/* UDP socket connected to host:port; 0 or -1 */
int rig_open(rig_link_t *l, const char *host, int port);
/* the shared key from a file (trailing whitespace removed, 16..1024 bytes): 0; -1 unreadable or wrong size;
 * -2 authentication unavailable (built without OpenSSL) */
int rig_set_key_file(rig_link_t *l, const char *path);
/* HELLO (a fresh nonce every 100 ms) until WELCOME, then the first measurement, within timeout_ns:
 * 1 started (first measurement in *m), 0 no answer, -1 socket error, -2 refused (reason in l->refused) */
int rig_start(rig_link_t *l, double theta0, double duration, int64_t timeout_ns, rig_meas_t *m);
int rig_send_cmd(rig_link_t *l, double u, uint32_t meas_seq, uint32_t flags);
int rig_send_bye(rig_link_t *l);
/* Wait until deadline_ns (CLOCK_MONOTONIC) for measurements of the session (id, tag, seq checked); keeps
 * the newest one with seq > after_seq. Returns 1 when one was received, 0 on timeout, -1 on error. */
int rig_recv_meas(rig_link_t *l, uint32_t after_seq, int64_t deadline_ns, rig_meas_t *m);
void rig_close(rig_link_t *l);

#endif
