/*
 * transmotion.h: C API of the transmotion engine, exact CPU inference for
 * Social-Transmotion (pedestrian trajectory prediction).
 *
 * Library: libtransmotion_capi.so / libtransmotion_capi.a, built by
 * `cargo build --release -p transmotion-capi` (see README.md, "C API").
 * This header is hand-written; capi/tests/header.rs checks that every
 * declaration here matches the library's definitions.
 *
 * CONVENTIONS
 *
 * - Every function that can fail returns a tm_status; TM_OK (0) is success.
 *   On failure, tm_last_error() gives a one-line message saying what was
 *   expected and what was found. Output parameters are written only on
 *   success.
 * - Every pointer parameter is checked: NULL gives TM_ERR_NULL (except where
 *   a parameter is documented as "may be NULL").
 * - The library never lets a Rust panic cross into C: an internal error
 *   gives TM_ERR_PANIC (and is a bug worth reporting).
 * - Arrays are row-major float (float32), or double (float64) in the
 *   functions named *_f64, with the sizes in the comments, taken from the
 *   model (tm_model_info). Input arrays must hold at least that many
 *   elements; output arrays are given with their length in elements
 *   (`out_len`: floats, or doubles for *_f64) and checked.
 * - Positions are world coordinates (metres for the shipped models), as the
 *   model was trained; predictions come back in the same frame.
 * - WORLD COORDINATES IN FLOAT64. The engine keeps world coordinates in
 *   float64 from input to output (the model runs in float32 on coordinates
 *   relative to the primary's last position, subtracted and added back in
 *   float64). Use the *_f64 functions for positions at map scale (UTM:
 *   easting ~5e5 m, northing ~5e6 m): tm_scene_set_trajectory_f64,
 *   tm_scene_set_pose_3d_f64 and tm_predict*_f64. The float variants are
 *   LOSSY there: a float has a 24-bit mantissa, so a position near 5e6 m is
 *   rounded to a multiple of 0.5 m (an error of up to 0.25 m on input and
 *   again on output); near the origin (|x| < ~1e3 m) they lose under 1e-4 m.
 *   Boxes (sizes and an angle) and 2D cues (image pixels) are not world
 *   positions and have float setters only.
 *
 * THREAD SAFETY
 *
 * - tm_model is immutable after tm_model_load: share one model between any
 *   number of threads.
 * - tm_session, tm_scene, tm_attention and tm_tracker are per-thread
 *   objects: each may be used by one thread at a time (moving one between
 *   threads is fine).
 *   Give every thread its own session (a session is the workspace of one
 *   prediction; tm_predict* never allocate memory).
 * - tm_last_error() is per thread.
 *
 * LIFETIMES
 *
 * - tm_model_free may be called while sessions, scenes or attention maps of
 *   that model still exist: a session keeps the model's weights alive until
 *   tm_session_free. Every *_free accepts NULL and must be called once.
 * - Strings returned by tm_version() and tm_status_name() are static.
 * - The string returned by tm_last_error() stays valid until the next failing
 *   call on the same thread.
 * - Pointers returned by tm_attention_cmt / _st / _st_agents point into the
 *   tm_attention and stay valid until the next tm_predict_with_attention with
 *   it, or tm_attention_free.
 * - Input arrays are copied during the call; the caller may reuse them as
 *   soon as the call returns.
 * - The weights file is memory-mapped: do not modify or truncate it while a
 *   model is loaded (install new weights by renaming a new file over it).
 */
#ifndef TRANSMOTION_H
#define TRANSMOTION_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------ types */

typedef enum tm_status {
    TM_OK = 0,
    TM_ERR_NULL = 1,                /* a required pointer was NULL */
    TM_ERR_INVALID_ARGUMENT = 2,    /* an index, size or string is out of range or malformed */
    TM_ERR_IO = 3,                  /* the weights file cannot be opened or read */
    TM_ERR_WEIGHTS = 4,             /* the file is not a valid transmotion weights file */
    TM_ERR_UNSUPPORTED_VERSION = 5, /* the file's format version is newer than this library */
    TM_ERR_SCENE = 6,               /* the scene does not fit the model (shape, cue, missing primary position) */
    TM_ERR_TOO_MANY_AGENTS = 7,     /* more agents than the session / attention maps / model allow */
    TM_ERR_NON_FINITE_OUTPUT = 8,   /* the prediction is NaN or infinite (inputs of absurd magnitude) */
    TM_ERR_PANIC = 9                /* internal error caught at the boundary (a bug) */
} tm_status;

/* A cue: one kind of per-agent input. (1u << cue) is its bit in tm_model_info.cues. */
typedef enum tm_cue {
    TM_CUE_TRAJECTORY = 0, /* x, y per frame */
    TM_CUE_BOX_3D = 1,     /* h, w, l, rot_z per frame */
    TM_CUE_BOX_2D = 2,     /* left, top, width, height per frame (image pixels) */
    TM_CUE_POSE_3D = 3,    /* x, y, z per joint per frame */
    TM_CUE_POSE_2D = 4     /* u, v per joint per frame (image pixels) */
} tm_cue;

/* The model's shape. */
typedef struct tm_model_info {
    size_t t_obs;      /* observed frames per agent (9, or 8 for ETH-UCY models) */
    size_t t_pred;     /* predicted frames (12) */
    size_t joints;     /* joints per pose (22) */
    uint32_t cues;     /* bit (1u << tm_cue) set for each cue the model has */
    size_t seq_len;    /* S: CMT tokens per agent */
    size_t d_model;    /* model width */
    size_t num_heads;  /* attention heads */
    size_t layers_cmt; /* cross-modality transformer layers */
    size_t layers_st;  /* social transformer layers */
    size_t max_agents; /* the most agents a scene may have (rows of the person table) */
} tm_model_info;

/* The shape of attention maps after a prediction. T = rows = t_obs + t_pred. */
typedef struct tm_attention_shape {
    size_t rows;       /* T: the primary's trajectory tokens (t_obs observed, then t_pred latent queries) */
    size_t t_obs;      /* observed frames */
    size_t seq_len;    /* S: columns of a CMT map */
    size_t heads;      /* heads per layer */
    size_t layers_cmt; /* CMT layers */
    size_t layers_st;  /* ST layers */
    size_t agents;     /* N of the last prediction (0: none yet) */
    size_t primary;    /* scene index of the last prediction's primary agent */
} tm_attention_shape;

typedef struct tm_model tm_model;         /* loaded weights: immutable, shareable between threads */
typedef struct tm_session tm_session;     /* per-thread workspace */
typedef struct tm_scene tm_scene;         /* one scene's inputs */
typedef struct tm_attention tm_attention; /* attention maps of one prediction */
typedef struct tm_tracker tm_tracker;     /* tracks fed one frame at a time, predicted per frame */

/* ---------------------------------------------------------------- library */

/* The library version, e.g. "0.1.0". Static string. */
const char* tm_version(void);

/* The message of this thread's last failed call, "" if none. Valid until the
 * next failing call on this thread. Never NULL. */
const char* tm_last_error(void);

/* A static name for a tm_status value, e.g. "TM_ERR_SCENE"
 * ("TM_UNKNOWN_STATUS" for any other int). Never NULL. */
const char* tm_status_name(int status);

/* ------------------------------------------------------------------ model */

/* Loads (memory-maps) and fully checks a weights file written by
 * converter/export.py. `path`: NUL-terminated UTF-8. On success *out is a new
 * model; free it with tm_model_free. */
tm_status tm_model_load(const char* path, tm_model** out);

/* Frees a model (NULL is ignored). Sessions made from it stay usable. */
void tm_model_free(tm_model* model);

/* The model's shape. */
tm_status tm_model_info_get(const tm_model* model, tm_model_info* out);

/* ---------------------------------------------------------------- session */

/* A workspace for scenes of up to `max_agents` agents (1 ..= info.max_agents).
 * Allocates everything a prediction needs now. Free with tm_session_free. */
tm_status tm_session_new(const tm_model* model, size_t max_agents, tm_session** out);

/* tm_session_new with `threads` (1 ..= 64) threads working on each prediction:
 * the session starts threads - 1 persistent worker threads of its own. The
 * predictions are bit for bit those of a 1-thread session. The session is
 * still used by one calling thread at a time. */
tm_status tm_session_new_threads(const tm_model* model, size_t max_agents, size_t threads,
                                 tm_session** out);

/* tm_session_new_threads with `n_cpus` threads, worker i (1 ..= n_cpus - 1)
 * pinned to logical CPU cpus[i] (Linux). cpus[0] belongs to the thread that
 * calls tm_predict, which the session does not own and does not pin: pin it
 * yourself (tm_pin_current_thread). TM_ERR_INVALID_ARGUMENT if a CPU does not
 * exist or this process may not use it, or off Linux. */
tm_status tm_session_new_pinned(const tm_model* model, size_t max_agents, const size_t* cpus,
                                size_t n_cpus, tm_session** out);

/* Pins the calling thread to logical CPU `cpu` (Linux; elsewhere
 * TM_ERR_INVALID_ARGUMENT). */
tm_status tm_pin_current_thread(size_t cpu);

/* Frees a session (NULL is ignored). */
void tm_session_free(tm_session* session);

/* ------------------------------------------------------------------ scene */

/* An empty scene shaped for `model` (its t_obs and joints). The scene does
 * not keep the model alive; use it with models of the same shape. Free with
 * tm_scene_free. */
tm_status tm_scene_new(const tm_model* model, tm_scene** out);

/* Frees a scene (NULL is ignored). */
void tm_scene_free(tm_scene* scene);

/* Removes every agent, keeping the memory: a scene refilled every frame
 * allocates nothing once it has reached its largest size. */
tm_status tm_scene_clear(tm_scene* scene);

/* Adds an agent with every value missing. `id` (NUL-terminated UTF-8) may be
 * NULL: the agent's index as a string. `out_index` may be NULL; otherwise it
 * receives the agent's index (0, 1, 2, ... in the order added). */
tm_status tm_scene_add_agent(tm_scene* scene, const char* id, size_t* out_index);

/* Number of agents. */
tm_status tm_scene_agents(const tm_scene* scene, size_t* out);

/* Chooses the agent tm_predict predicts (default 0). */
tm_status tm_scene_set_primary(tm_scene* scene, size_t agent);

/* Per-cue setters for one agent, all frames at once, oldest frame first.
 * `present` marks each point present (non-zero) or missing (0); it may be NULL,
 * meaning every point is present. A missing point's values are ignored; a
 * present one must be finite. Each cue of each agent may be set once per
 * fill (a second call fails with TM_ERR_INVALID_ARGUMENT; tm_scene_clear and
 * refill instead). A cue never set is "not available" for that agent. Setting
 * a cue the model does not have fails with TM_ERR_SCENE. On failure the scene
 * is unchanged. The primary agent's last observed position must be present. */

/* xy[t_obs * 2], present[t_obs]. Lossy at map scale: see CONVENTIONS. */
tm_status tm_scene_set_trajectory(tm_scene* scene, size_t agent, const float* xy,
                                  const uint8_t* present);
/* tm_scene_set_trajectory with xy in double: world coordinates as given. A
 * present value must also fit a float (|v| <= FLT_MAX), as everywhere. */
tm_status tm_scene_set_trajectory_f64(tm_scene* scene, size_t agent, const double* xy,
                                      const uint8_t* present);
/* values[t_obs * 4] (h, w, l, rot_z), present[t_obs] */
tm_status tm_scene_set_box_3d(tm_scene* scene, size_t agent, const float* values,
                              const uint8_t* present);
/* values[t_obs * 4] (left, top, width, height), present[t_obs] */
tm_status tm_scene_set_box_2d(tm_scene* scene, size_t agent, const float* values,
                              const uint8_t* present);
/* values[t_obs * joints * 3] (frame-major, then joint: x, y, z), present[t_obs * joints] */
tm_status tm_scene_set_pose_3d(tm_scene* scene, size_t agent, const float* values,
                               const uint8_t* present);
/* tm_scene_set_pose_3d with values in double (joints given in world coordinates). */
tm_status tm_scene_set_pose_3d_f64(tm_scene* scene, size_t agent, const double* values,
                                   const uint8_t* present);
/* values[t_obs * joints * 2] (frame-major, then joint: u, v), present[t_obs * joints] */
tm_status tm_scene_set_pose_2d(tm_scene* scene, size_t agent, const float* values,
                               const uint8_t* present);

/* ---------------------------------------------------------------- predict
 *
 * Each prediction comes in two forms: *_f64 writes double, the engine's own
 * float64 world coordinates; the float form writes the same positions
 * rounded to float (lossy at map scale: see CONVENTIONS). */

/* Predicts the scene's primary agent: out[t_pred * 2] world positions (x, y per
 * frame); out_len is the length of `out` in floats (>= t_pred * 2). */
tm_status tm_predict(tm_session* session, const tm_scene* scene, float* out, size_t out_len);
/* tm_predict into double: out_len in doubles (>= t_pred * 2). */
tm_status tm_predict_f64(tm_session* session, const tm_scene* scene, double* out,
                         size_t out_len);

/* Predicts agent `agent` as the primary (the others keep their order). */
tm_status tm_predict_agent(tm_session* session, const tm_scene* scene, size_t agent, float* out,
                           size_t out_len);
/* tm_predict_agent into double. */
tm_status tm_predict_agent_f64(tm_session* session, const tm_scene* scene, size_t agent,
                               double* out, size_t out_len);

/* Predicts every agent in turn as the primary: out[agents * t_pred * 2],
 * agent-major (out_len >= agents * t_pred * 2). */
tm_status tm_predict_all(tm_session* session, const tm_scene* scene, float* out, size_t out_len);
/* tm_predict_all into double. */
tm_status tm_predict_all_f64(tm_session* session, const tm_scene* scene, double* out,
                             size_t out_len);

/* -------------------------------------------------------------- attention
 *
 * The primary agent's attention probabilities, softmax(Q K^T / sqrt(d_model /
 * num_heads)), of every layer and head: for each of its T = t_obs + t_pred
 * trajectory / latent-query tokens (rows),
 * - CMT map [T x S]: over the S tokens of its own sequence, in CMT order
 *   (trajectory T tokens, then 3D box t_obs, 2D box t_obs, 3D pose
 *   t_obs*joints, 2D pose t_obs*joints, the cues the model has; a pose token
 *   is t * joints + j); tm_attention_cue_tokens gives each cue's columns;
 * - ST map [T x N*T]: over every agent's T tokens, scene order (agent a's
 *   tokens are columns a*T .. a*T+T-1);
 * - ST agents map [T x N]: the ST map summed over each agent's tokens.
 * Each row sums to 1 (CMT and ST maps). The normal tm_predict path does not
 * compute them and is not slowed by their existence. */

/* Room for the maps of `model` on scenes of up to `max_agents` agents. */
tm_status tm_attention_new(const tm_model* model, size_t max_agents, tm_attention** out);

/* Frees attention maps (NULL is ignored). */
void tm_attention_free(tm_attention* attention);

/* tm_predict_agent (the same prediction, bit for bit) that also fills `attention`. */
tm_status tm_predict_with_attention(tm_session* session, const tm_scene* scene, size_t agent,
                                    float* out, size_t out_len, tm_attention* attention);
/* tm_predict_with_attention with the positions in double. */
tm_status tm_predict_with_attention_f64(tm_session* session, const tm_scene* scene,
                                        size_t agent, double* out, size_t out_len,
                                        tm_attention* attention);

/* The maps' shape (agents is 0 before the first successful prediction). */
tm_status tm_attention_shape_get(const tm_attention* attention, tm_attention_shape* out);

/* *out = the CMT map [T x S] of `layer`, `head` (borrowed; see LIFETIMES). */
tm_status tm_attention_cmt(const tm_attention* attention, size_t layer, size_t head,
                           const float** out);

/* *out = the ST map [T x N*T] of `layer`, `head` (borrowed). */
tm_status tm_attention_st(const tm_attention* attention, size_t layer, size_t head,
                          const float** out);

/* *out = the per-agent ST map [T x N] of `layer`, `head` (borrowed). */
tm_status tm_attention_st_agents(const tm_attention* attention, size_t layer, size_t head,
                                 const float** out);

/* The columns [*start, *start + *count) of `cue` (a tm_cue value) in a CMT map. */
tm_status tm_attention_cue_tokens(const tm_attention* attention, int cue, size_t* start,
                                  size_t* count);

/* Temporal attention of CMT layer `layer`: out[t], t < t_obs, is the attention
 * on the primary's trajectory token t, averaged over heads and over the
 * t_pred latent-query rows. out_len must be t_obs. */
tm_status tm_attention_temporal(const tm_attention* attention, size_t layer, float* out,
                                size_t out_len);

/* ---------------------------------------------------------------- tracker
 *
 * A live feed of tracked agents, one frame at a time, to every agent of the
 * latest frame predicted (the Rust Tracker, engine/src/tracker.rs; README,
 * "Tracker"). Each frame gives a time stamp in seconds (strictly increasing;
 * any rate: each track's history is resampled to the model's step,
 * tm_tracker_dt) and one observation per tracked agent, keyed by a uint64_t
 * id: a world position in double and, for a model with those cues,
 * optionally boxes and poses (tm_tracker_observe_cues). A track unseen for
 * t_obs steps is dropped.
 *
 * tm_tracker_predict predicts every track of the latest frame as the
 * primary, its neighbours chosen by `transmotion eval`'s rule: every other
 * track seen in the window, in id order, or only the `nearest` K nearest
 * and / or those within `radius` metres, and never more than the scene's
 * agents allow (the tracker's max_agents, the session's, the model's person
 * table). All of a frame's scenes run as one batch (Session::predict_batch).
 *
 * Memory: everything is allocated by tm_tracker_new*: the tracks' histories
 * and one scene per track, each for min(max_agents, tracks) agents (about
 * 8 KB per agent for t_obs 8 and 22 joints, so tracks x min(max_agents,
 * tracks) x 8 KB in all); tm_tracker_observe and tm_tracker_predict never
 * allocate (except for the message of an error).
 *
 * Errors: a refused frame (time not increasing or not finite, a non-finite
 * value or one beyond float range, a box the model has no cue for, a
 * duplicate id, more live tracks than the capacity, a full history) is
 * TM_ERR_INVALID_ARGUMENT with the tracker's message, and leaves the tracker
 * exactly as it was. The tracker does not keep its model alive; use it with
 * sessions of that model. */

/* Passed as `nearest` to tm_tracker_predict: no cap on the neighbour count. */
#define TM_NEIGHBOURS_ALL ((size_t)-1)

/* A tracker for `model`'s frames, cues and step: up to `tracks` live tracks,
 * each keeping its `history` newest observations (a window needs every
 * observation of the last t_obs steps: r * t_obs + 1 for r frames per step,
 * see tm_tracker_new_at_rate; a frame that would push one of those out is
 * refused). Scenes hold up to `max_agents` agents (1 ..= info.max_agents):
 * the primary and max_agents - 1 neighbours at most. */
tm_status tm_tracker_new(const tm_model* model, size_t tracks, size_t history,
                         size_t max_agents, tm_tracker** out);

/* tm_tracker_new for tracks observed at most `per_step` times per model step
 * (1: at the model rate): history = per_step * t_obs + 1. */
tm_status tm_tracker_new_at_rate(const tm_model* model, size_t tracks, size_t per_step,
                                 size_t max_agents, tm_tracker** out);

/* Frees a tracker (NULL is ignored). */
void tm_tracker_free(tm_tracker* tracker);

/* Drops every track and the time, as if new. */
tm_status tm_tracker_clear(tm_tracker* tracker);

/* *out = the model step in seconds (0.4 for the ETH-UCY models). */
tm_status tm_tracker_dt(const tm_tracker* tracker, double* out);

/* Takes one frame at time `t` (seconds): `n` observations, ids[n] (distinct)
 * and xy[n * 2] world positions in double. ids and xy may be NULL when n is 0
 * (a frame with nobody in it). All or nothing: on failure the tracker is
 * unchanged. */
tm_status tm_tracker_observe(tm_tracker* tracker, double t, size_t n, const uint64_t* ids,
                             const double* xy);

/* tm_tracker_observe with boxes: box_3d[n * 4] (h, w, l, rot_z) and
 * box_2d[n * 4] (left, top, width, height), each NULL when the frame gives
 * none; box_*_present[n] marks which observations give one (NULL: all). */
tm_status tm_tracker_observe_boxes(tm_tracker* tracker, double t, size_t n, const uint64_t* ids,
                                   const double* xy, const double* box_3d,
                                   const uint8_t* box_3d_present, const double* box_2d,
                                   const uint8_t* box_2d_present);

/* The visual cues of one frame's n observations, for tm_tracker_observe_cues.
 * Each array is NULL when the frame gives none of that cue (a cue the model
 * does not have must be NULL); each mask is NULL when everything its array
 * holds is present. Poses are frame-major per observation: observation i,
 * joint j is at (i * joints + j) * channels, its flag at i * joints + j. */
typedef struct tm_frame_cues {
    const double* box_3d;            /* [n * 4] h, w, l, rot_z */
    const uint8_t* box_3d_present;   /* [n] */
    const double* box_2d;            /* [n * 4] left, top, width, height */
    const uint8_t* box_2d_present;   /* [n] */
    const double* pose_3d;           /* [n * joints * 3] x, y, z */
    const uint8_t* pose_3d_present;  /* [n * joints] */
    const double* pose_2d;           /* [n * joints * 2] u, v */
    const uint8_t* pose_2d_present;  /* [n * joints] */
} tm_frame_cues;

/* tm_tracker_observe with any of the model's cues (`cues` may be NULL: none). */
tm_status tm_tracker_observe_cues(tm_tracker* tracker, double t, size_t n, const uint64_t* ids,
                                  const double* xy, const tm_frame_cues* cues);

/* *out = the number of tracks of the latest frame: how many
 * tm_tracker_predict predicts (0 before the first frame). */
tm_status tm_tracker_frame_tracks(const tm_tracker* tracker, size_t* out);

/* Predicts every track of the latest frame with `session` (of the tracker's
 * model): out_ids[n] their ids (increasing) and out[n * t_pred * 2] their
 * predicted world positions in double, track-major, *out_n = n. `nearest`:
 * keep only that many nearest neighbours (TM_NEIGHBOURS_ALL: no cap);
 * `radius`: only those within that many metres (INFINITY from math.h: no
 * radius; negative or NaN is an error). ids_len and out_len are the lengths
 * of out_ids (ids) and out (doubles), checked against n (tm_tracker_frame_tracks).
 * Outputs are written only on success; the tracker is never changed. */
tm_status tm_tracker_predict(tm_tracker* tracker, tm_session* session, size_t nearest,
                             double radius, uint64_t* out_ids, size_t ids_len, double* out,
                             size_t out_len, size_t* out_n);

#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* TRANSMOTION_H */
