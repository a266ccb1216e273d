/* The test harness: the node core driven by text lines on stdin, its frames on stdout
 * (tests/test_c_controller.py; docs/c-controller.md). Arguments as the SocketCAN main.
 *
 *   R T ID FLAGS LEN HEX   a frame received at wall time T [s] (FLAGS: 1 extended, 2 remote,
 *                          4 error frame; HEX: LEN bytes)
 *   C T                    the node's 10 ms cycle at wall time T [s]
 *
 * Each frame the node sends is one line "TX ID HEX"; at the end "REPORT {json}".
 * With --wcet N it runs N control steps on a synthetic measurement stream instead and prints
 * the execution times of one step (vawt_ctl_step) and of one whole tick (three frames in, the
 * command out) as one JSON object. */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "vawt.h"
#include "vawt_e2e.h"
#include "vawt_host.h"
#include "vawt_node.h"

#define HIST_NS 100000 /* execution-time histogram: 1 ns bins up to 100 us */

static struct vawt_host host;
static struct vawt_node node;
static uint32_t hist_step[HIST_NS], hist_tick[HIST_NS];

static int print_frame(void *ctx, const struct vawt_frame *f)
{
    int i;
    (void)ctx;
    printf("TX %lu ", (unsigned long)f->id);
    for (i = 0; i < f->len; i++)
        printf("%02x", f->data[i]);
    printf("\n");
    return 0;
}

static int drop_frame(void *ctx, const struct vawt_frame *f)
{
    (void)ctx;
    (void)f;
    return 0;
}

static int parse_frame(const char *line, double *t, struct vawt_frame *f)
{
    unsigned long id;
    unsigned flags, len, i;
    char hex[17];
    memset(f, 0, sizeof *f);
    memset(hex, 0, sizeof hex);
    if (sscanf(line, "R %lf %lu %u %u %16s", t, &id, &flags, &len, hex) < 4 || len > 8)
        return -1;
    f->id = (uint32_t)id;
    f->flags = (uint8_t)flags;
    f->len = (uint8_t)len;
    for (i = 0; i < len; i++) {
        unsigned byte;
        if (sscanf(hex + 2 * i, "%2x", &byte) != 1)
            return -1;
        f->data[i] = (uint8_t)byte;
    }
    return 0;
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static void record(uint32_t *hist, double ns, double *max_ns, double *sum_ns)
{
    long bin = (long)ns;
    hist[bin < HIST_NS ? bin : HIST_NS - 1]++;
    if (ns > *max_ns)
        *max_ns = ns;
    *sum_ns += ns;
}

static long quantile(const uint32_t *hist, long steps, double q)
{
    long seen = 0, bin;
    for (bin = 0; bin < HIST_NS; bin++) {
        seen += hist[bin];
        if (seen >= q * steps)
            return bin;
    }
    return HIST_NS;
}

/* the three frames of tick k: U_w, omega_r, I_L, V_L of a gusty synthetic wind */
static void tick_frames(long k, struct vawt_frame f[3], uint8_t counter)
{
    double t = k * 0.01, u = 8.0 + 2.0 * sin(0.2 * t) + 0.5 * sin(3.1 * t);
    struct vawt_plant_meas_a_t a;
    struct vawt_plant_meas_b_t b;
    struct vawt_plant_status_t s;
    int i;
    memset(&a, 0, sizeof a);
    memset(&b, 0, sizeof b);
    memset(&s, 0, sizeof s);
    a.plant_meas_a_counter = b.plant_meas_b_counter = s.plant_status_counter = counter;
    a.u_w = (int16_t)lround(u / 0.01);
    a.omega_r = (int16_t)lround(2.6 * u / 0.01);
    a.meas_a_tick16 = b.meas_b_tick16 = (uint16_t)(k & 0xFFFF);
    b.i_l = (int16_t)lround(0.2 * u * u / 0.001);
    b.v_l = (int16_t)lround(3.0 * u / 0.01);
    s.plant_mode = 1;
    s.tick = (uint32_t)k;
    s.timing_mode = 1;
    vawt_plant_meas_a_pack(f[0].data, &a, 8);
    vawt_plant_meas_b_pack(f[1].data, &b, 8);
    vawt_plant_status_pack(f[2].data, &s, 8);
    f[0].id = VAWT_PLANT_MEAS_A_FRAME_ID;
    f[1].id = VAWT_PLANT_MEAS_B_FRAME_ID;
    f[2].id = VAWT_PLANT_STATUS_FRAME_ID;
    for (i = 0; i < 3; i++) {
        f[i].len = 8;
        f[i].flags = 0;
        f[i].data[0] = vawt_e2e_crc(f[i].data, (uint8_t)(f[i].id & 0xFFu));
    }
}

static int wcet(long steps)
{
    struct vawt_ctl ctl;
    struct vawt_frame f[3];
    double max_step = 0, sum_step = 0, max_tick = 0, sum_tick = 0, sink = 0;
    long k;
    int i;
    vawt_ctl_init(&ctl, &host.policy);
    vawt_node_init(&node, &host.policy, NULL, 0, 0, NULL, NULL, drop_frame, NULL);
    for (k = 0; k < steps; k++) {
        double z[4], t0, t1;
        tick_frames(k, f, (uint8_t)(k & 0xF));
        z[0] = vawt_plant_meas_a_u_w_decode((int16_t)(f[0].data[2] | f[0].data[3] << 8));
        z[1] = 2.6 * z[0];
        z[2] = 0.3 * z[0] * z[0];
        z[3] = 3.0 * z[0];
        t0 = now_ns();
        sink += vawt_ctl_step(&ctl, z);
        t1 = now_ns();
        record(hist_step, t1 - t0, &max_step, &sum_step);
        t0 = now_ns();
        for (i = 0; i < 3; i++)
            vawt_node_rx(&node, &f[i], k * 0.01);
        t1 = now_ns();
        record(hist_tick, t1 - t0, &max_tick, &sum_tick);
    }
    printf("{\"steps\": %ld, \"step_max_ns\": %.0f, \"step_mean_ns\": %.1f, "
           "\"step_p50_ns\": %ld, \"step_p9999_ns\": %ld, \"tick_max_ns\": %.0f, "
           "\"tick_mean_ns\": %.1f, \"tick_p50_ns\": %ld, \"tick_p9999_ns\": %ld, "
           "\"node_steps\": %lu, \"checksum\": %.3f}\n",
           steps, max_step, sum_step / steps, quantile(hist_step, steps, 0.5),
           quantile(hist_step, steps, 0.9999), max_tick, sum_tick / steps,
           quantile(hist_tick, steps, 0.5), quantile(hist_tick, steps, 0.9999),
           (unsigned long)node.steps, sink);
    return 0;
}

int main(int argc, char **argv)
{
    char line[256], err[256];
    if (vawt_host_parse(argc, argv, &host, err, sizeof err) != 0) {
        fprintf(stderr, "harness: %s\n", err);
        return 2;
    }
    if (host.wcet_steps > 0)
        return wcet(host.wcet_steps);
    vawt_node_init(&node, &host.policy, host.key_len ? host.key : NULL, host.key_len,
                   host.highest_freshness, vawt_host_store_freshness, &host, print_frame, NULL);
    while (fgets(line, sizeof line, stdin) != NULL) {
        struct vawt_frame f;
        double t;
        if (line[0] == 'C' && sscanf(line, "C %lf", &t) == 1) {
            vawt_node_cycle(&node, t);
        } else if (parse_frame(line, &t, &f) == 0) {
            vawt_node_rx(&node, &f, t);
        } else {
            fprintf(stderr, "harness: bad line: %s", line);
            return 2;
        }
    }
    fputs(VAWT_CAL_PIPE_REPORT, stdout);
    vawt_host_report(stdout, &node);
    printf("\n");
    return 0;
}
