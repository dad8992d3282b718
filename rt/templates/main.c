/* Real-time loop of the compiled SMPC: periodic at SMPC_TS with absolute deadlines
 * (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)), talking to a rig over UDP (rig_udp.h).
 *
 *   smpc_rt [--host 127.0.0.1] [--port 5600] [--steps 1000] [--theta0 RAD] [--log run.csv]
 *           [--timing timing.csv] [--read-timeout-ms T] [--give-up N] [--key-file FILE]
 *   smpc_rt --bench N [--bench-states FILE] [--bench-warm SEQ]
 *                          time N solves (no rig) at pseudo-random states or at the rows of FILE
 *                          (SMPC_NX numbers per row, cycled); prints median / p99 / max [us];
 *                          --bench-warm SEQ: the rows are runs of SEQ consecutive samples, each
 *                          solved from the previous one's shifted active set (the loop's way);
 *                          the Farkas-certificate cache is off for random states and starts
 *                          empty at each pass over a sequence file
 *
 * Period k starts at t_k = t_first + k Ts - 1 ms (t_first: arrival of the first measurement),
 * waits for a new measurement until t_k + read timeout (default Ts/2), runs the controller
 * (estimate, QP ladder, fallback, clamp, safety), sends the command and records it; the
 * deadline is t_{k+1}. Logs: the rig-log CSV t,u,theta,w_tip (plants/flexible_arm/logs.py;
 * non-fresh samples repeat the last finite measurement) and a timing CSV
 * k,t_wake_s,wake_late_us,compute_us,sent_before_deadline_us,miss,fresh,exit_code,level,
 * iterations,safety,meas_seq; both flushed every second. Exit status 0, or 3 when the rig stopped
 * answering for --give-up consecutive samples (the safe state was written until then), 4 when the
 * rig refused the session (its reason on stderr). --key-file: the shared key of the authenticated
 * protocol (rig_udp.h; refused with exit status 2 when the bundle was built without OpenSSL).
 */
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "rig_udp.h"
#include "smpc_ctrl.h"

static struct timespec to_ts(int64_t ns)
{
    struct timespec t;
    t.tv_sec = (time_t)(ns / 1000000000LL);
    t.tv_nsec = (long)(ns % 1000000000LL);
    return t;
}

static void sleep_until(int64_t ns)
{
    struct timespec t = to_ts(ns);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR) {
    }
}

static uint64_t rng_state = 0x9E3779B97F4A7C15ULL;
static double urand(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return (double)(rng_state >> 11) / 9007199254740992.0 * 2.0 - 1.0;
}

#define SMPC_BENCH_MAX 200000
static int64_t bench_dt[SMPC_BENCH_MAX];
static int64_t bench_best[SMPC_BENCH_MAX]; /* per state: its fastest solve */
static double bench_x[SMPC_BENCH_MAX][SMPC_NX];

static int cmp_i64(const void *a, const void *b)
{
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* Time n solves of smpc_solve_state. States: the rows of states_path (SMPC_NX numbers per
 * row, cycled when n exceeds their count) or, without a file, pseudo-random in [-0.1, 0.1].
 * seq > 0: the states are consecutive samples of runs of seq samples each, solved as the rig's
 * loop does (smpc_warm_shift + smpc_solve_state_warm from the previous sample's active set, cold
 * at the start of each run; the shift is timed too).
 * Prints one JSON line: solves, mean_us, min_us, median_us, p99_us, max_us (over all solves),
 * states, warm_seq, and state_median_us, state_p99_us: the median and p99 over the states of each
 * state's fastest solve (the Python benchmark's measure: best of its repeats). */
static int bench(int n, const char *states_path, int seq)
{
    static smpc_step_t out;
    static smpc_qp_warm_t warm;
    int nstates = 0;
    if (n < 1 || n > SMPC_BENCH_MAX) {
        fprintf(stderr, "smpc_rt: --bench N needs 1 <= N <= %d\n", SMPC_BENCH_MAX);
        return 2;
    }
    if (states_path) {
        FILE *f = fopen(states_path, "r");
        if (!f) { fprintf(stderr, "smpc_rt: cannot open %s\n", states_path); return 2; }
        while (nstates < SMPC_BENCH_MAX) {
            int i = 0;
            for (; i < SMPC_NX; ++i) if (fscanf(f, "%lf", &bench_x[nstates][i]) != 1) break;
            if (i < SMPC_NX) break;
            ++nstates;
        }
        fclose(f);
        if (nstates == 0) { fprintf(stderr, "smpc_rt: no state (%d numbers per row) in %s\n", SMPC_NX, states_path); return 2; }
    } else {
        nstates = n;
        for (int k = 0; k < n; ++k) for (int i = 0; i < SMPC_NX; ++i) bench_x[k][i] = urand() * 0.1;
    }
    int64_t total = 0;
    for (int k = 0; k < nstates; ++k) bench_best[k] = INT64_MAX;
    /* random states: no certificate cache (a repeated state would be proved by its own
     * certificate), the offline certificates of the bundle on; sequences: the cache starts empty
     * at each pass and learns from the samples already solved in it, as on the rig */
    if (seq == 0) smpc_cert_enable(0);
    for (int k = 0; k < n; ++k) {
        const int ks = k % nstates;
        const double *x = bench_x[ks];
        if (seq > 0 && ks == 0) smpc_cert_reset();
        if (seq > 0 && ks % seq == 0) warm.n = 0;
        int64_t t0 = rig_now_ns();
        if (seq > 0) {
            smpc_solve_state_next(x, &warm, &out);
        } else {
            smpc_solve_state(x, &out);
        }
        int64_t dt = rig_now_ns() - t0;
        bench_dt[k] = dt;
        if (dt < bench_best[ks]) bench_best[ks] = dt;
        total += dt;
    }
    const int ns = nstates < n ? nstates : n; /* states solved at least once */
    qsort(bench_best, (size_t)ns, sizeof(bench_best[0]), cmp_i64);
    int s99 = (int)ceil(0.99 * ns) - 1;
    if (s99 < 0) s99 = 0;
    double smed = ns % 2 ? bench_best[ns / 2] / 1e3 : 0.5 * (bench_best[ns / 2 - 1] + bench_best[ns / 2]) / 1e3;
    qsort(bench_dt, (size_t)n, sizeof(bench_dt[0]), cmp_i64);
    int i99 = (int)ceil(0.99 * n) - 1;
    if (i99 < 0) i99 = 0;
    double median = n % 2 ? bench_dt[n / 2] / 1e3 : 0.5 * (bench_dt[n / 2 - 1] + bench_dt[n / 2]) / 1e3;
    printf("{\"solves\": %d, \"mean_us\": %.3f, \"min_us\": %.3f, \"median_us\": %.3f, \"p99_us\": %.3f, "
           "\"max_us\": %.3f, \"states\": %d, \"warm_seq\": %d, \"state_median_us\": %.3f, \"state_p99_us\": %.3f}\n",
           n, total / 1e3 / n, bench_dt[0] / 1e3, median, bench_dt[i99] / 1e3, bench_dt[n - 1] / 1e3, nstates, seq, smed,
           bench_best[s99] / 1e3);
    return 0;
}

int main(int argc, char **argv)
{
    const char *host = "127.0.0.1", *log_path = "run.csv", *timing_path = "timing.csv", *key_file = NULL;
    int port = 5600, steps = 1000, give_up = 50;
    double theta0 = 0.0, read_timeout_ms = SMPC_TS * 500.0;
    int bench_n = 0, do_bench = 0;
    const char *bench_states = NULL;
    int bench_seq = 0;
    for (int i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--bench") && v) { bench_n = atoi(argv[++i]); do_bench = 1; }
        else if (!strcmp(a, "--bench-states") && v) bench_states = argv[++i];
        else if (!strcmp(a, "--bench-warm") && v) bench_seq = atoi(argv[++i]);
        else if (!strcmp(a, "--host") && v) host = argv[++i];
        else if (!strcmp(a, "--port") && v) port = atoi(argv[++i]);
        else if (!strcmp(a, "--steps") && v) steps = atoi(argv[++i]);
        else if (!strcmp(a, "--theta0") && v) theta0 = atof(argv[++i]);
        else if (!strcmp(a, "--log") && v) log_path = argv[++i];
        else if (!strcmp(a, "--timing") && v) timing_path = argv[++i];
        else if (!strcmp(a, "--read-timeout-ms") && v) read_timeout_ms = atof(argv[++i]);
        else if (!strcmp(a, "--give-up") && v) give_up = atoi(argv[++i]);
        else if (!strcmp(a, "--key-file") && v) key_file = argv[++i];
        else { fprintf(stderr, "smpc_rt: unknown or incomplete option %s\n", a); return 2; }
    }
    if (do_bench) {
        if (bench_seq < 0) { fprintf(stderr, "smpc_rt: --bench-warm SEQ needs SEQ >= 0\n"); return 2; }
        return bench(bench_n, bench_states, bench_seq);
    }
    if (steps < 1 || give_up < 1) { fprintf(stderr, "smpc_rt: --steps and --give-up must be >= 1\n"); return 2; }
    static rig_link_t link;
    if (rig_open(&link, host, port) != 0) { fprintf(stderr, "smpc_rt: cannot open UDP %s:%d\n", host, port); return 2; }
    if (key_file) {
        int kr = rig_set_key_file(&link, key_file);
        if (kr == -2) {
            fprintf(stderr, "smpc_rt: --key-file: authentication unavailable: this bundle was built without OpenSSL "
                            "(libcrypto)\n");
            return 2;
        }
        if (kr != 0) {
            fprintf(stderr, "smpc_rt: --key-file: cannot read %d to %d bytes of key from %s\n", RIG_MIN_KEY,
                    RIG_MAX_KEY, key_file);
            return 2;
        }
    }
    FILE *lf = fopen(log_path, "w"), *tf = fopen(timing_path, "w");
    if (!lf || !tf) { fprintf(stderr, "smpc_rt: cannot write the logs\n"); return 2; }
    fprintf(lf, "t,u,theta,w_tip\n");
    fprintf(tf, "k,t_wake_s,wake_late_us,compute_us,sent_before_deadline_us,miss,fresh,exit_code,level,iterations,safety,meas_seq\n");

    const int64_t Ts_ns = (int64_t)llround(SMPC_TS * 1e9);
    const int64_t rto_ns = (int64_t)llround(read_timeout_ms * 1e6);
    static smpc_ctrl_t ctrl;
    static smpc_step_t out;
    smpc_ctrl_reset(&ctrl);
    rig_meas_t m;
    memset(&m, 0, sizeof(m));
    uint32_t last_seq = 0;
    /* HELLO until WELCOME; the first measurement fixes the phase */
    int got = rig_start(&link, theta0, steps * SMPC_TS, 2000000000LL, &m);
    if (got == -2) { fprintf(stderr, "smpc_rt: the rig refused the session: %s\n", rig_reason(link.refused)); return 4; }
    if (got != 1) { fprintf(stderr, "smpc_rt: the rig does not answer\n"); return 3; }
    const int64_t t_first = rig_now_ns() - 1000000LL;
    double theta = m.theta, w = m.w_tip;
    int misses = 0, stale_run = 0, rc = 0, have = 1;
    double max_late_us = 0.0, sum_late_us = 0.0, max_compute_us = 0.0;
    int codes[9] = {0};
    for (int k = 0; k < steps; ++k) {
        const int64_t tk = t_first + k * Ts_ns;
        int fresh;
        if (k == 0) {
            fresh = 1;
        } else {
            sleep_until(tk);
            fresh = rig_recv_meas(&link, last_seq, tk + rto_ns, &m) == 1;
        }
        int64_t t_wake = rig_now_ns();
        double late_us = (t_wake - tk) / 1e3;
        if (fresh) {
            last_seq = m.seq;
            have = 1;
        }
        double y[SMPC_NY > 2 ? SMPC_NY : 2] = {fresh ? m.theta : NAN, fresh ? m.w_tip : NAN};
        int64_t t0 = rig_now_ns();
        smpc_ctrl_step(&ctrl, y, fresh && have, &out);
        int64_t t1 = rig_now_ns();
        rig_send_cmd(&link, out.u[0], last_seq, (uint32_t)out.safety);
        int64_t t_sent = rig_now_ns();
        int miss = t_sent > tk + Ts_ns;
        misses += miss;
        if (fresh && isfinite(m.theta) && isfinite(m.w_tip)) { theta = m.theta; w = m.w_tip; }
        stale_run = fresh ? 0 : stale_run + 1;
        double comp_us = (t1 - t0) / 1e3;
        if (late_us > max_late_us) max_late_us = late_us;
        if (comp_us > max_compute_us) max_compute_us = comp_us;
        sum_late_us += late_us;
        if (out.exit_code >= 0 && out.exit_code <= 8) codes[out.exit_code] += 1;
        fprintf(lf, "%.6f,%.17g,%.17g,%.17g\n", k * SMPC_TS, out.u[0], theta, w);
        fprintf(tf, "%d,%.9f,%.3f,%.3f,%.3f,%d,%d,%d,%d,%d,%d,%u\n", k, (t_wake - t_first) / 1e9, late_us, comp_us,
                (tk + Ts_ns - t_sent) / 1e3, miss, fresh, out.exit_code, out.level, out.iterations, out.safety, last_seq);
        if ((k + 1) % (int)(1.0 / SMPC_TS + 0.5) == 0) { fflush(lf); fflush(tf); }
        if (stale_run >= give_up) { rc = 3; break; }
    }
    rig_send_bye(&link);
    fclose(lf);
    fclose(tf);
    const rig_dropped_t *d = &link.dropped;
    unsigned dropped = d->malformed + d->version + d->untagged + d->unexpected_tag + d->tag + d->session + d->replayed + d->type;
    int authenticated = link.keyed;
    rig_close(&link);
    printf("{\"steps\": %d, \"misses\": %d, \"max_wake_late_us\": %.3f, \"mean_wake_late_us\": %.3f, "
           "\"max_compute_us\": %.3f, \"latched\": %d, \"exit_codes\": [%d, %d, %d, %d, %d, %d, %d, %d, %d], \"rc\": %d, "
           "\"authenticated\": %d, \"dropped_packets\": %u}\n",
           steps, misses, max_late_us, sum_late_us / steps, max_compute_us, ctrl.latched, codes[0], codes[1], codes[2],
           codes[3], codes[4], codes[5], codes[6], codes[7], codes[8], rc, authenticated, dropped);
    return rc;
}
