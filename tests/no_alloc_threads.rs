//! A two-thread session allocates nothing per prediction on any thread: a
//! process-wide counting allocator (this binary holds this one test only).

mod common;

use common::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use transmotion::{Model, Plan, Scene};
use transmotion_kernels::{LayerPlan, Split};

struct Counting;
static COUNT: AtomicUsize = AtomicUsize::new(0);
// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        COUNT.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        COUNT.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn two_thread_predictions_do_not_allocate_on_any_thread() {
    for name in ["jta-full", "jrdb-full"] {
        let model =
            Model::load(fixtures_dir().join(format!("{name}.weights.safetensors"))).unwrap();
        let c = model.config().clone();
        for n in [1usize, 3, 8] {
            let mut scene = Scene::for_config(&c);
            for a in 0..n {
                scene.add_agent(&a.to_string());
                for t in 0..c.t_obs {
                    scene
                        .set_position(a, t, [a as f64 + 0.4 * t as f64, 0.5 * a as f64])
                        .unwrap();
                }
            }
            let mut session = model.session_with_threads(n, 2).unwrap();
            let mut out = vec![[0f64; 2]; n * c.t_pred];
            // Every split of the short layers (the hand-over's chain too).
            for split in Split::ALL {
                let layer = LayerPlan::DEFAULT.with_split(split);
                session.set_plan(Plan {
                    cmt: layer,
                    st: layer,
                });
                session.predict_all(&scene, &mut out).unwrap(); // workers warm up
                let before = COUNT.load(Ordering::SeqCst);
                for _ in 0..3 {
                    session.predict_all(&scene, &mut out).unwrap();
                    session.predict(&scene, &mut out[..c.t_pred]).unwrap();
                }
                assert_eq!(
                    COUNT.load(Ordering::SeqCst) - before,
                    0,
                    "{name} N={n} split {}: allocations with 2 threads",
                    split.name()
                );
            }
        }
    }
    a_group_parallel_batch_does_not_allocate_on_any_thread();
}

/// A batch of many groups runs group-parallel (each thread its own
/// workspace, whole groups at a time): nothing allocates there either.
/// (Called from the test above: the counter is process-wide, so one test.)
fn a_group_parallel_batch_does_not_allocate_on_any_thread() {
    let model = Model::load(fixtures_dir().join("jrdb-full.weights.safetensors")).unwrap();
    let c = model.config().clone();
    // Scenes of 40 agents: each a group of its own, six groups on two threads.
    let scenes: Vec<Scene> = (0..6)
        .map(|k| {
            let mut scene = Scene::for_config(&c);
            for a in 0..40 {
                scene.add_agent(&a.to_string());
                for t in 0..c.t_obs {
                    let xy = [a as f64 * 0.7 + 0.4 * t as f64, 0.5 * a as f64 + k as f64];
                    scene.set_position(a, t, xy).unwrap();
                }
            }
            scene
        })
        .collect();
    let mut session = model.session_with_threads(40, 2).unwrap();
    let mut out = vec![[0f64; 2]; scenes.len() * c.t_pred];
    session.predict_batch(&scenes, &mut out).unwrap(); // workers warm up
    let before = COUNT.load(Ordering::SeqCst);
    for _ in 0..3 {
        session.predict_batch(&scenes, &mut out).unwrap();
    }
    assert_eq!(
        COUNT.load(Ordering::SeqCst) - before,
        0,
        "group-parallel batch: allocations with 2 threads"
    );
}
