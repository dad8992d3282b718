/* Native timing harness of Algorithm 1 on the structured solver (experiments/benchmarks/bench_sdp_c.py).
 *
 *   sdp_bench STATES [REPEAT]
 *
 * STATES: text, one state per line (SDP_NX numbers, model units), e.g. a recorded closed loop. The
 * states are stepped in order (the stability memory and the warm starts carried along, as in the
 * loop) by one controller instance (smpc_sdp_ctrl_create of the bundle's smpc_sdp_data), REPEAT times
 * (default 1; the memory and warm starts are reset before each pass). Per step
 * one line: pass, step, exit code, solves, unknown, Newton iterations, wall ns of smpc_sdp_ctrl_step
 * (CLOCK_MONOTONIC around the call), its thread CPU ns (CLOCK_THREAD_CPUTIME_ID: the time the step
 * computed, without the preemptions of a loaded machine), u. */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "smpc_sdp_ctrl.h"

#define MAXSTEPS 200000

static double states[MAXSTEPS][SDP_NX];

static double clock_ns(clockid_t id)
{
    struct timespec ts;
    clock_gettime(id, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    if (argc < 2) { fprintf(stderr, "usage: %s STATES [REPEAT]\n", argv[0]); return 2; }
    FILE *f = fopen(argv[1], "r");
    if (!f) { perror(argv[1]); return 2; }
    int n = 0;
    while (n < MAXSTEPS) {
        int ok = 1;
        for (int p = 0; p < SDP_NX && ok; ++p) ok = fscanf(f, "%lf", &states[n][p]) == 1;
        if (!ok) break;
        ++n;
    }
    fclose(f);
    const int repeat = argc > 2 ? atoi(argv[2]) : 1;
    smpc_sdp_ctrl_t *ctl = smpc_sdp_ctrl_create(&smpc_sdp_data);
    if (!ctl) { fprintf(stderr, "the bundle's problem has no ladder or does not fit\n"); return 2; }
    smpc_sdp_step_t out;
    for (int r = 0; r < repeat; ++r) {
        smpc_sdp_reset(smpc_sdp_ctrl_solver(ctl));
        smpc_sdp_ctrl_reset(ctl);
        for (int k = 0; k < n; ++k) {
            const double c0 = clock_ns(CLOCK_THREAD_CPUTIME_ID), t0 = clock_ns(CLOCK_MONOTONIC);
            smpc_sdp_ctrl_step(ctl, states[k], &out);
            const double dt = clock_ns(CLOCK_MONOTONIC) - t0, dc = clock_ns(CLOCK_THREAD_CPUTIME_ID) - c0;
            printf("%d %d %d %d %d %d %.0f %.0f", r, k, out.exit_code, out.solves, out.unknown, out.iterations, dt, dc);
            for (int p = 0; p < SDP_NU; ++p) printf(" %.17g", out.u[p]);
            printf("\n");
        }
    }
    smpc_sdp_ctrl_free(ctl);
    return 0;
}
