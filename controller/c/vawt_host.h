/* What the node needs from a POSIX host, shared by the SocketCAN main and the test harness: the
 * command line (policy, theta, key file), the key file, the freshness state file beside it
 * (docs/bus.md, "Freshness") and the node's report line. The heap-free core is vawt_node.c. */
#ifndef VAWT_HOST_H
#define VAWT_HOST_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "vawt_calib.h"
#include "vawt_node.h"

#define VAWT_HOST_PATH_MAX 4096

struct vawt_host {
    struct vawt_policy policy;
    const char *channel;                    /* --channel (the SocketCAN main) */
    uint8_t key[VAWT_CAL_KEY_MAX_BYTES];
    size_t key_len;                         /* 0: no key */
    char accepted_path[VAWT_HOST_PATH_MAX]; /* <key file>.accepted */
    uint32_t highest_freshness;             /* --highest: the state file's value */
    long wcet_steps;                        /* --wcet N (the harness) */
};

/* argv: --policy kw2 | --policy rbf --policy-id N --version V --theta v1,...,vn, and optionally
 * --key-file KEY --highest F, --channel CH, --wcet N. 0, or -1 with a one-line message in err. */
int vawt_host_parse(int argc, char **argv, struct vawt_host *h, char *err, size_t err_len);
/* vawt_freshness_store for ctx = struct vawt_host: temporary file, fsync, rename */
int vawt_host_store_freshness(void *ctx, uint32_t freshness);
/* the node's report as one JSON object (the keys of controller/node.py's report) */
void vawt_host_report(FILE *out, const struct vawt_node *n);

#endif
