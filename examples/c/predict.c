/*
 * predict.c: the transmotion C API end to end.
 *
 *     predict WEIGHTS.safetensors
 *
 * Loads a model, builds a scene of three pedestrians with every cue the
 * model has (some frames, boxes and joints missing, the third agent without
 * a pose), predicts the primary, then every agent in turn, then the primary
 * again with its attention maps, and prints the results.
 *
 * Every input value is a short binary fraction (multiples of 1/64), so float
 * and double hold it exactly: capi/tests/c_example.rs rebuilds the same
 * scene through the Rust API and checks that the numbers printed here are
 * bit for bit the Rust API's (printed with %.9g, which round-trips a float,
 * and %.17g for the double prediction, which round-trips a double).
 *
 * Build (see README.md, "C API"):
 *     cc -std=c99 -I include examples/c/predict.c -L target/release \
 *        -ltransmotion_capi -Wl,-rpath,$PWD/target/release -o predict
 */
#include <stdio.h>
#include <stdlib.h>

#include "transmotion.h"

#define CHECK(call)                                                              \
    do {                                                                         \
        tm_status status_ = (call);                                              \
        if (status_ != TM_OK) {                                                  \
            fprintf(stderr, "predict: %s failed: %s: %s\n", #call,               \
                    tm_status_name(status_), tm_last_error());                   \
            exit(1);                                                             \
        }                                                                        \
    } while (0)

enum { AGENTS = 3 };

static int has(const tm_model_info* info, tm_cue cue) { return (info->cues >> cue) & 1u; }

static void print_positions(const char* label, const float* xy, size_t n) {
    printf("%s:", label);
    for (size_t i = 0; i < 2 * n; i++) printf(" %.9g", xy[i]);
    printf("\n");
}

/* Fills `scene` with the example's three agents; buffers are sized from `info`. */
static void build_scene(tm_scene* scene, const tm_model_info* info) {
    const size_t t_obs = info->t_obs, joints = info->joints;
    float* xy = malloc(t_obs * 2 * sizeof(float));            /* [t_obs x 2] */
    float* box = malloc(t_obs * 4 * sizeof(float));           /* [t_obs x 4] */
    float* pose = malloc(t_obs * joints * 3 * sizeof(float)); /* [t_obs x joints x 3] */
    uint8_t* present = malloc(t_obs * joints);                /* [t_obs (x joints)] */
    if (!xy || !box || !pose || !present) {
        fprintf(stderr, "predict: out of memory\n");
        exit(1);
    }
    const char* ids[AGENTS] = {"ped-0", "ped-1", "ped-2"};
    for (size_t a = 0; a < AGENTS; a++) {
        size_t index;
        CHECK(tm_scene_add_agent(scene, ids[a], &index));

        for (size_t t = 0; t < t_obs; t++) {
            xy[2 * t] = 1.0f + 0.5f * a + 0.375f * t;
            xy[2 * t + 1] = 2.0f - 0.75f * a + 0.125f * t * (a + 1);
            present[t] = !(a == 1 && t == 0); /* agent 1: first frame missing */
        }
        CHECK(tm_scene_set_trajectory(scene, index, xy, present));

        if (has(info, TM_CUE_BOX_3D)) {
            for (size_t t = 0; t < t_obs; t++) {
                float* b = &box[4 * t];
                b[0] = 1.75f, b[1] = 0.625f, b[2] = 0.5f, b[3] = 0.125f * t;
            }
            CHECK(tm_scene_set_box_3d(scene, index, box, NULL)); /* NULL: all present */
        }
        if (has(info, TM_CUE_BOX_2D)) {
            for (size_t t = 0; t < t_obs; t++) {
                float* b = &box[4 * t];
                b[0] = 300.0f + 4.0f * t + 50.0f * a, b[1] = 200.0f + a;
                b[2] = 60.0f + 0.5f * t, b[3] = 160.0f - 0.25f * t;
                present[t] = !(a == 2 && t == 3); /* agent 2: one box missing */
            }
            CHECK(tm_scene_set_box_2d(scene, index, box, present));
        }
        if (a == 2) continue; /* agent 2 gives no pose at all */
        for (int cue = TM_CUE_POSE_3D; cue <= TM_CUE_POSE_2D; cue++) {
            if (!has(info, (tm_cue)cue)) continue;
            const size_t ch = cue == TM_CUE_POSE_3D ? 3 : 2;
            for (size_t t = 0; t < t_obs; t++) {
                for (size_t j = 0; j < joints; j++) {
                    float* p = &pose[(t * joints + j) * ch];
                    p[0] = xy[2 * t] + 0.03125f * j;
                    p[1] = xy[2 * t + 1] - 0.0625f * j;
                    if (ch == 3) p[2] = 0.078125f * j;
                    /* agent 0: joint 5 missing at frame 2 */
                    present[t * joints + j] = !(a == 0 && t == 2 && j == 5);
                }
            }
            if (cue == TM_CUE_POSE_3D)
                CHECK(tm_scene_set_pose_3d(scene, index, pose, present));
            else
                CHECK(tm_scene_set_pose_2d(scene, index, pose, present));
        }
    }
    free(xy);
    free(box);
    free(pose);
    free(present);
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
    printf("transmotion %s: t_obs=%zu t_pred=%zu joints=%zu cues=0x%x\n", tm_version(),
           info.t_obs, info.t_pred, info.joints, (unsigned)info.cues);

    /* One session per thread; this program has one thread. */
    tm_session* session = NULL;
    CHECK(tm_session_new(model, AGENTS, &session));
    tm_scene* scene = NULL;
    CHECK(tm_scene_new(model, &scene));
    build_scene(scene, &info);

    const size_t n = info.t_pred * 2;
    float* future = malloc(AGENTS * n * sizeof(float)); /* [AGENTS x t_pred x 2] */
    if (!future) return 1;

    CHECK(tm_predict(session, scene, future, n));
    print_positions("primary 0", future, info.t_pred);

    /* The same prediction in double: the engine's own float64 world
     * coordinates (use the *_f64 functions for map-scale coordinates). */
    double future64[2 * 64];
    if (info.t_pred <= 64) {
        CHECK(tm_predict_f64(session, scene, future64, 2 * 64));
        printf("double primary 0:");
        for (size_t i = 0; i < n; i++) printf(" %.17g", future64[i]);
        printf("\n");
    }

    CHECK(tm_predict_all(session, scene, future, AGENTS * n));
    for (size_t a = 0; a < AGENTS; a++) {
        char label[32];
        snprintf(label, sizeof label, "all %zu", a);
        print_positions(label, future + a * n, info.t_pred);
    }

    /* Attention maps of agent 1 as the primary. */
    tm_attention* attention = NULL;
    CHECK(tm_attention_new(model, AGENTS, &attention));
    CHECK(tm_predict_with_attention(session, scene, 1, future, n, attention));
    print_positions("attention 1", future, info.t_pred);
    tm_attention_shape shape;
    CHECK(tm_attention_shape_get(attention, &shape));

    float temporal[64];
    if (shape.t_obs <= 64) {
        CHECK(tm_attention_temporal(attention, shape.layers_cmt - 1, temporal, shape.t_obs));
        printf("temporal (last CMT layer, mean over heads and queries):");
        for (size_t t = 0; t < shape.t_obs; t++) printf(" %.4f", temporal[t]);
        printf("\n");
    }
    /* Which agents the last latent query looks at in the last ST layer, head 0. */
    const float* per_agent = NULL;
    CHECK(tm_attention_st_agents(attention, shape.layers_st - 1, 0, &per_agent));
    printf("st agents (last layer, head 0, last query):");
    for (size_t a = 0; a < shape.agents; a++)
        printf(" %.4f", per_agent[(shape.rows - 1) * shape.agents + a]);
    printf("\n");

    /* Errors are values: a scene whose primary has no last position is refused. */
    tm_scene* bad = NULL;
    CHECK(tm_scene_new(model, &bad));
    CHECK(tm_scene_add_agent(bad, NULL, NULL));
    tm_status status = tm_predict(session, bad, future, n);
    printf("empty trajectory: %s (%s)\n", tm_status_name(status), tm_last_error());

    tm_scene_free(bad);
    tm_attention_free(attention);
    free(future);
    tm_scene_free(scene);
    tm_session_free(session);
    tm_model_free(model);
    return status == TM_ERR_SCENE ? 0 : 1;
}
