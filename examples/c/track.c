/*
 * track.c: the transmotion tracker through the C API.
 *
 *     track WEIGHTS.safetensors
 *
 * Feeds a tracker one frame at a time, the way vehicle software sees a
 * tracked scene: five pedestrians walking, one leaving for a while and one
 * arriving late, frames at the model's step. After every frame it predicts
 * every pedestrian of that frame in one call (tm_tracker_predict: one scene
 * per pedestrian, its neighbours by `transmotion eval`'s rule, one batched
 * prediction) and prints the predictions in double. It also shows a refused
 * frame (a time stamp that does not increase), which changes nothing.
 *
 * Every input is a short binary fraction, so the same feed in Rust
 * (capi/tests/c_example.rs) gives the same numbers; they are printed with
 * %.17g, which round-trips a double, and checked bit for bit.
 *
 * Build (see README.md, "C API"):
 *     cc -std=c99 -I include examples/c/track.c -L target/release \
 *        -ltransmotion_capi -Wl,-rpath,$PWD/target/release -o track
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "transmotion.h"

#define CHECK(call)                                                              \
    do {                                                                         \
        tm_status status_ = (call);                                              \
        if (status_ != TM_OK) {                                                  \
            fprintf(stderr, "track: %s failed: %s: %s\n", #call,                 \
                    tm_status_name(status_), tm_last_error());                   \
            exit(1);                                                             \
        }                                                                        \
    } while (0)

enum { PEDESTRIANS = 5, FRAMES = 16, TRACKS = 8, MAX_AGENTS = 8 };

/* Whether pedestrian p is seen in frame k: p 3 leaves for frames 5..9, p 4
 * arrives at frame 6. */
static int seen(int p, int k) {
    if (p == 3) return k < 5 || k >= 10;
    if (p == 4) return k >= 6;
    return 1;
}

int main(int argc, char** argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s WEIGHTS.safetensors\n", argv[0]);
        return 2;
    }
    tm_model* model = NULL;
    CHECK(tm_model_load(argv[1], &model));
    tm_model_info info;
    CHECK(tm_model_info_get(model, &info));

    /* Up to TRACKS live tracks, observed at the model rate (one frame per
     * step); scenes of up to MAX_AGENTS agents. Everything is allocated here. */
    tm_tracker* tracker = NULL;
    CHECK(tm_tracker_new_at_rate(model, TRACKS, 1, MAX_AGENTS, &tracker));
    tm_session* session = NULL;
    CHECK(tm_session_new(model, MAX_AGENTS, &session));
    double dt;
    CHECK(tm_tracker_dt(tracker, &dt));
    printf("tracker: %d tracks, step %g s, t_obs=%zu t_pred=%zu\n", TRACKS, dt, info.t_obs,
           info.t_pred);

    uint64_t ids[PEDESTRIANS];
    double xy[PEDESTRIANS * 2];
    uint64_t out_ids[TRACKS];
    const size_t per_track = info.t_pred * 2;
    double* out = malloc(TRACKS * per_track * sizeof(double)); /* [TRACKS x t_pred x 2] */
    if (!out) return 1;

    for (int k = 0; k < FRAMES; k++) {
        size_t n = 0;
        for (int p = 0; p < PEDESTRIANS; p++) {
            if (!seen(p, k)) continue;
            ids[n] = 100 + 10 * (uint64_t)p;
            xy[2 * n] = 0.5 * p + 0.375 * k;
            xy[2 * n + 1] = 1.0 - 0.75 * p + 0.125 * k * (p % 2);
            n++;
        }
        const double t = k * dt;
        CHECK(tm_tracker_observe(tracker, t, n, ids, xy));
        if (k == 8) {
            /* A frame at the same time again is refused; the tracker is unchanged. */
            tm_status status = tm_tracker_observe(tracker, t, n, ids, xy);
            printf("repeated time: %s (%s)\n", tm_status_name(status), tm_last_error());
        }

        size_t tracks;
        CHECK(tm_tracker_frame_tracks(tracker, &tracks));
        size_t got;
        CHECK(tm_tracker_predict(tracker, session, TM_NEIGHBOURS_ALL, INFINITY, out_ids, TRACKS,
                                 out, TRACKS * per_track, &got));
        if (got != tracks) return 1;
        for (size_t i = 0; i < got; i++) {
            printf("frame %d id %llu:", k, (unsigned long long)out_ids[i]);
            for (size_t j = 0; j < per_track; j++) printf(" %.17g", out[i * per_track + j]);
            printf("\n");
        }
    }

    free(out);
    tm_session_free(session);
    tm_tracker_free(tracker);
    tm_model_free(model);
    return 0;
}
