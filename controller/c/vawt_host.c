/* See vawt_host.h. */
#define _POSIX_C_SOURCE 200809L
#include "vawt_host.h"

#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>


static int fail(char *err, size_t err_len, const char *what, const char *arg)
{
    snprintf(err, err_len, "%s%s", what, arg ? arg : "");
    return -1;
}

static int read_key(struct vawt_host *h, const char *path, char *err, size_t err_len)
{
    int fd = open(path, O_RDONLY);
    ssize_t got;
    if (fd < 0)
        return fail(err, err_len, "cannot open key file ", path);
    got = read(fd, h->key, sizeof h->key);
    close(fd);
    if (got < 1)
        return fail(err, err_len, "cannot read key file ", path);
    h->key_len = (size_t)got;
    if (snprintf(h->accepted_path, sizeof h->accepted_path, "%s.accepted", path) >=
        (int)sizeof h->accepted_path)
        return fail(err, err_len, "key file path too long: ", path);
    return 0;
}

static int parse_theta(const char *text, double *theta, int *n)
{
    char *end;
    *n = 0;
    while (*text && *n < VAWT_CAL_N_RICH) {
        theta[(*n)++] = strtod(text, &end);
        if (end == text)
            return -1;
        text = *end == ',' ? end + 1 : end;
    }
    return *text ? -1 : 0;
}

int vawt_host_parse(int argc, char **argv, struct vawt_host *h, char *err, size_t err_len)
{
    const char *policy = NULL, *theta_text = NULL;
    long policy_id = VAWT_CAL_POLICY_RBF_PAPER, version = 0;
    double theta[VAWT_CAL_N_RICH];
    int i, n;
    memset(h, 0, sizeof *h);
    for (i = 1; i < argc; i++) {
        const char *opt = argv[i], *val = i + 1 < argc ? argv[i + 1] : NULL;
        if (val == NULL)
            return fail(err, err_len, "option needs a value: ", opt);
        i++;
        if (strcmp(opt, "--policy") == 0)
            policy = val;
        else if (strcmp(opt, "--policy-id") == 0)
            policy_id = strtol(val, NULL, 10);
        else if (strcmp(opt, "--version") == 0)
            version = strtol(val, NULL, 10);
        else if (strcmp(opt, "--theta") == 0)
            theta_text = val;
        else if (strcmp(opt, "--channel") == 0)
            h->channel = val;
        else if (strcmp(opt, "--highest") == 0)
            h->highest_freshness = (uint32_t)strtoul(val, NULL, 10);
        else if (strcmp(opt, "--wcet") == 0)
            h->wcet_steps = strtol(val, NULL, 10);
        else if (strcmp(opt, "--key-file") == 0) {
            if (read_key(h, val, err, err_len) != 0)
                return -1;
        } else
            return fail(err, err_len, "unknown option ", opt);
    }
    if (policy != NULL && strcmp(policy, "kw2") == 0) {
        vawt_policy_kw2(&h->policy);
        return 0;
    }
    if (policy == NULL || strcmp(policy, "rbf") != 0)
        return fail(err, err_len, "--policy must be kw2 or rbf", NULL);
    if (theta_text == NULL || parse_theta(theta_text, theta, &n) != 0)
        return fail(err, err_len, "--theta needs 12 or 42 comma-separated numbers", NULL);
    if (version < 0 || version > 0xFFFF)
        return fail(err, err_len, "--version must be 0 .. 65535", NULL);
    if (vawt_policy_rbf(&h->policy, theta, n, (int)policy_id, (uint16_t)version) != VAWT_THETA_OK)
        return fail(err, err_len, "--theta is not a valid theta", NULL);
    return 0;
}

int vawt_host_store_freshness(void *ctx, uint32_t freshness)
{
    const struct vawt_host *h = ctx;
    char tmp[VAWT_HOST_PATH_MAX + 32], dir[VAWT_HOST_PATH_MAX], text[64];
    char *slash;
    int fd, len, ok;
    snprintf(tmp, sizeof tmp, "%s.tmp%ld", h->accepted_path, (long)getpid());
    len = snprintf(text, sizeof text, "{\"highest_accepted_freshness\": %lu}\n",
                   (unsigned long)freshness);
    fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC, 0600);
    if (fd < 0)
        return -1;
    ok = write(fd, text, (size_t)len) == len && fsync(fd) == 0;
    ok = close(fd) == 0 && ok;
    if (!ok || rename(tmp, h->accepted_path) != 0) {
        unlink(tmp);
        return -1;
    }
    strcpy(dir, h->accepted_path);
    slash = strrchr(dir, '/');
    if (slash != NULL) {
        *slash = '\0';
        fd = open(slash == dir ? "/" : dir, O_RDONLY);
        if (fd >= 0) {
            (void)fsync(fd);
            close(fd);
        }
    }
    return 0;
}

static const char *policy_name(int policy_id)
{
    switch (policy_id) {
    case VAWT_CAL_POLICY_KW2:
        return "c:kw2";
    case VAWT_CAL_POLICY_RLMCMC:
        return "c:rlmcmc";
    case VAWT_CAL_POLICY_RBF_RICH:
        return "c:rbf-rich";
    default:
        return "c:rbf-paper";
    }
}

void vawt_host_report(FILE *out, const struct vawt_node *n)
{
    uint32_t i, shown;
    fprintf(out, "{\"role\": \"controller\", \"implementation\": \"c\", \"frames_sent\": %lu, "
                 "\"frames_received\": %lu, \"frames_rejected\": %lu, "
                 "\"frames_rejected_by_reason\": {",
            (unsigned long)n->frames_sent, (unsigned long)n->frames_received,
            (unsigned long)vawt_node_rejected(n));
    for (i = 0; i < VAWT_R_N_REASONS; i++)
        fprintf(out, "%s\"%s\": %lu", i ? ", " : "", vawt_reject_names[i],
                (unsigned long)n->rejects[i]);
    fprintf(out, "}, \"listener_errors\": 0, \"send_errors\": %lu, \"steps\": %lu, "
                 "\"incomplete_ticks\": %lu, \"stale_events\": %lu, \"held_commands\": %lu, "
                 "\"params_applied\": %lu, \"param_applied_ticks\": [",
            (unsigned long)n->send_errors, (unsigned long)n->steps,
            (unsigned long)n->incomplete_ticks, (unsigned long)n->stale_events,
            (unsigned long)n->held_commands, (unsigned long)n->params_applied);
    shown = n->params_applied < VAWT_APPLIED_TICKS_MAX ? n->params_applied
                                                       : VAWT_APPLIED_TICKS_MAX;
    for (i = 0; i < shown; i++)
        fprintf(out, "%s%lu", i ? ", " : "", (unsigned long)n->applied_ticks[i]);
    fprintf(out, "], \"param_rejects\": {");
    for (i = 0; i < VAWT_P_N_REASONS; i++)
        fprintf(out, "%s\"%s\": %lu", i ? ", " : "", vawt_param_reject_names[i],
                (unsigned long)n->param.rejects[i]);
    fprintf(out, "}, \"param_auth\": \"%s\", \"param_freshness\": ",
            n->param.key ? "hmac-sha256-64" : "none");
    if (n->param.key)
        fprintf(out, "%lu", (unsigned long)n->param.highest_freshness);
    else
        fprintf(out, "null");
    fprintf(out, ", \"policy\": \"%s\", \"policy_id\": %d, \"param_version\": %u}",
            policy_name(n->ctl.policy.policy_id), n->ctl.policy.policy_id,
            (unsigned)n->ctl.policy.version);
}
