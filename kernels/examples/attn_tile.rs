//! Experiment: one attention head, s keys, bq=64 rows, dh=16, per tile size, interleaved.
use std::time::Instant;
use transmotion_kernels::RowsMut;
use transmotion_kernels::{attention_head_with_tile, KeysValues};
fn main() {
    let s: usize = std::env::args().nth(1).map_or(1280, |a| a.parse().unwrap());
    let (d, heads, bq) = (64, 4, 64);
    let mut x = 1u32;
    let mut r = || {
        x = x.wrapping_mul(1664525).wrapping_add(1013904223);
        (x >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let kv: Vec<f32> = (0..s * 2 * d).map(|_| r()).collect();
    let kt: Vec<f32> = (0..s * d).map(|_| r()).collect();
    let q: Vec<f32> = (0..bq * 16).map(|_| r()).collect();
    let keys = KeysValues {
        kv: &kv,
        kt: &kt,
        s,
        d,
        heads,
    };
    let tiles = [0usize, 32, 64, 128, 256, 512];
    let mut best = vec![f64::MAX; tiles.len()];
    let mut scratch = vec![0.0f32; bq * s + bq * 64];
    for _ in 0..30 {
        for (i, &t) in tiles.iter().enumerate() {
            let t0 = Instant::now();
            for _ in 0..20 {
                let mut ctx = q.clone();
                for h in 0..heads {
                    attention_head_with_tile(
                        RowsMut::new(&mut ctx, 16),
                        keys,
                        h,
                        &mut scratch,
                        bq,
                        t,
                    );
                }
            }
            best[i] = best[i].min(t0.elapsed().as_secs_f64() / 20.0 * 1e6);
        }
    }
    for (t, b) in tiles.iter().zip(&best) {
        println!("s={s} tile={t} us={b:.1}");
    }
}
