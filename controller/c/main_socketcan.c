/* The C controller node on Linux SocketCAN: a raw CAN socket with kernel receive filters for the
 * frames the controller consumes, the node core (vawt_node.c) and the pipe protocol of
 * dbc/protocol.py (its words from vawt_calib.h): READY once the socket is bound, STOP or end of
 * stdin to stop, REPORT {json} at the end; bad input is ERROR <line> and exit status 1. It stops by
 * itself when the plant reports DONE. Started by python -m controller.c.child, which checks the
 * controller spec and the key file and then execs this program (docs/c-controller.md). */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#include "vawt.h"
#include "vawt_calib.h"
#include "vawt_host.h"
#include "vawt_node.h"

static const uint32_t CONSUMED[] = {
    VAWT_PLANT_MEAS_A_FRAME_ID, VAWT_PLANT_MEAS_B_FRAME_ID, VAWT_PLANT_STATUS_FRAME_ID,
    VAWT_PARAM_HEADER_FRAME_ID, VAWT_PARAM_DATA_FRAME_ID, VAWT_PARAM_FRESH_FRAME_ID,
    VAWT_PARAM_AUTH_FRAME_ID};
#define N_CONSUMED (sizeof CONSUMED / sizeof CONSUMED[0])

static struct vawt_host host;
static struct vawt_node node;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int send_frame(void *ctx, const struct vawt_frame *f)
{
    int fd = *(const int *)ctx;
    struct can_frame cf;
    memset(&cf, 0, sizeof cf);
    cf.can_id = f->id;
    cf.can_dlc = f->len;
    memcpy(cf.data, f->data, f->len);
    return write(fd, &cf, sizeof cf) == (ssize_t)sizeof cf ? 0 : -1;
}

static int open_socket(const char *channel)
{
    struct can_filter filters[N_CONSUMED];
    struct sockaddr_can addr;
    size_t i;
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0)
        return -1;
    for (i = 0; i < N_CONSUMED; i++) {
        filters[i].can_id = CONSUMED[i];
        filters[i].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG; /* standard frames of this ID */
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)if_nametoindex(channel);
    if (addr.can_ifindex == 0 ||
        setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters) != 0 ||
        bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        int saved = errno;
        close(fd);
        errno = saved;
        return -1;
    }
    return fd;
}

/* stdin: true once it says STOP or ends */
static int stdin_says_stop(void)
{
    static char buf[64];
    static size_t used;
    ssize_t got = read(STDIN_FILENO, buf + used, sizeof buf - used - 1);
    if (got <= 0)
        return 1;
    used += (size_t)got;
    buf[used] = '\0';
    if (strstr(buf, VAWT_CAL_PIPE_STOP) != NULL)
        return 1;
    if (used > sizeof buf / 2) /* keep only the tail: a STOP may straddle reads */
        used = 0;
    return 0;
}

static void rx_frame(const struct can_frame *cf)
{
    struct vawt_frame f;
    memset(&f, 0, sizeof f);
    f.flags = (uint8_t)(((cf->can_id & CAN_EFF_FLAG) ? VAWT_FRAME_EXTENDED : 0) |
                        ((cf->can_id & CAN_RTR_FLAG) ? VAWT_FRAME_REMOTE : 0) |
                        ((cf->can_id & CAN_ERR_FLAG) ? VAWT_FRAME_ERROR : 0));
    f.id = cf->can_id & ((cf->can_id & CAN_EFF_FLAG) ? CAN_EFF_MASK : CAN_SFF_MASK);
    f.len = cf->can_dlc <= 8 ? cf->can_dlc : 8;
    memcpy(f.data, cf->data, f.len);
    vawt_node_rx(&node, &f, now_s());
}

int main(int argc, char **argv)
{
    char err[256];
    int fd;
    double next_cycle;
    signal(SIGINT, SIG_IGN); /* the supervisor stops its children through stdin */
    if (vawt_host_parse(argc, argv, &host, err, sizeof err) != 0 || host.channel == NULL) {
        printf(VAWT_CAL_PIPE_ERROR "controller c node: %s\n", host.channel ? err : "--channel is required");
        return 1;
    }
    fd = open_socket(host.channel);
    if (fd < 0) {
        printf(VAWT_CAL_PIPE_ERROR "controller c node: cannot open SocketCAN %s: %s\n", host.channel,
               strerror(errno));
        return 1;
    }
    vawt_node_init(&node, &host.policy, host.key_len ? host.key : NULL, host.key_len,
                   host.highest_freshness, vawt_host_store_freshness, &host, send_frame, &fd);
    if (host.key_len == 0)
        fprintf(stderr, "controller: no parameter key (--key-file or BENCH_PARAM_KEY_FILE): "
                        "parameter blocks are accepted on CRC-32 alone, unauthenticated\n");
    printf(VAWT_CAL_PIPE_READY "\n");
    fflush(stdout);
    next_cycle = now_s() + VAWT_CAL_DT_S;
    while (!node.done) {
        struct pollfd p[2];
        double wait = next_cycle - now_s();
        p[0].fd = fd;
        p[0].events = POLLIN;
        p[1].fd = STDIN_FILENO;
        p[1].events = POLLIN;
        if (poll(p, 2, wait > 0 ? (int)(wait * 1000.0) + 1 : 0) < 0 && errno != EINTR)
            break;
        if (p[0].revents & POLLIN) {
            struct can_frame cf;
            if (read(fd, &cf, sizeof cf) == (ssize_t)sizeof cf)
                rx_frame(&cf);
        }
        if ((p[1].revents & (POLLIN | POLLHUP)) && stdin_says_stop())
            break;
        if (now_s() >= next_cycle) {
            vawt_node_cycle(&node, now_s());
            next_cycle += VAWT_CAL_DT_S;
            if (next_cycle < now_s())
                next_cycle = now_s() + VAWT_CAL_DT_S;
        }
    }
    close(fd);
    fputs(VAWT_CAL_PIPE_REPORT, stdout);
    vawt_host_report(stdout, &node);
    printf("\n");
    fflush(stdout);
    return 0;
}
