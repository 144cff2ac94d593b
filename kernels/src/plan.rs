//! Kernel variants, and plans that pick one per product of an encoder layer.
//!
//! A [`Variant`] is one way to run the register-tiled micro-kernel: its tile
//! shape ([`Variant::tile`], an index into the path's table of shapes,
//! [`tile_shape`]) and how far ahead it prefetches `b`
//! ([`Variant::prefetch`], in steps of one or two rows of `b`:
//! [`Variant::prefetch_rows`]; 0 = none). Every variant computes every
//! element in the same order (`acc = 0; for p in 0..k { acc =
//! fma(a[i,p], b[p,j], acc) }`, then the epilogue), so **every variant gives
//! the same bits**; they differ only in how the elements are grouped into
//! tiles and what is prefetched, i.e. in speed. On the portable path the
//! variant is ignored (faer's GEMM runs).
//!
//! A [`LayerPlan`] holds one variant for each product ([`Site`]) of an
//! encoder layer, and how a short layer is spread over threads ([`Split`]);
//! [`Kernels`] is a path with a layer plan, what the encoder layer runs on.
//! Choosing the variants (by timing them) is the engine's planner
//! (`transmotion::plan`); the kernels crate only runs them and times one
//! product (`timing`: [`crate::time_variant`]).

use crate::path::Path;

/// How far ahead the fixed default prefetches ([`Variant::prefetch`]).
pub const DEFAULT_PREFETCH: u8 = 24;

/// The prefetch distances of the variants ([`Variant::prefetch`]; 0 = no
/// prefetch).
/// Every one is a valid plan entry and is tested for bits; a planner times
/// only the non-zero ones ([`Variant::candidates_for`]).
pub const PREFETCH_CHOICES: [u8; 3] = [DEFAULT_PREFETCH, 0, 48];

/// Tile shapes per SIMD path (index = [`Variant::tile`]).
pub const TILES: usize = 3;

/// One way of running the micro-kernel: a tile shape and a prefetch
/// distance. Bit-identical to every other variant (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Variant {
    /// Index into the path's tile shapes ([`tile_shape`]), `< TILES`.
    pub tile: u8,
    /// How far ahead of its loads the first row tile of a strip prefetches
    /// `b` (0: none), in steps of one row of `b` on AVX-512 and two rows on
    /// AVX2 ([`Variant::prefetch_rows`]).
    pub prefetch: u8,
}

impl Variant {
    /// The fixed default: the tile shape and prefetch distance the kernels
    /// were tuned with (on Zen 4).
    pub const DEFAULT: Variant = Variant {
        tile: 0,
        prefetch: DEFAULT_PREFETCH,
    };

    /// Every variant a planner tries on a path: the default first.
    pub fn candidates(path: Path) -> Vec<Variant> {
        if path == Path::Faer {
            return vec![Variant::DEFAULT];
        }
        let mut all = Vec::with_capacity(TILES * PREFETCH_CHOICES.len());
        for tile in 0..TILES as u8 {
            for prefetch in PREFETCH_CHOICES {
                all.push(Variant { tile, prefetch });
            }
        }
        all
    }

    /// The variants worth timing on a product whose `b` is cold (read from
    /// beyond L2: every tile shape at every non-zero prefetch distance) or
    /// hot (attention's keys and values, just written: the tile shapes at
    /// the default distance only, since the prefetch only fetches lines
    /// that are already in L1 there).
    ///
    /// No prefetch (distance 0) is not timed: the planner's cold weights
    /// come from a few MiB cycled through L3, where the hardware
    /// prefetchers alone keep up with a contiguous panel, so it looked up to
    /// 1.35x faster there; in whole predictions, whose weights stream from
    /// further away, it was the slowest of the three (Zen 3, AVX2,
    /// 16-column panels, jrdb N = 1: no prefetch 2340-2466 µs, 24 rows
    /// 2205-2396, 48 rows 2077-2134 in three interleaved rounds;
    /// benches/notes.md).
    pub fn candidates_for(path: Path, cold: bool) -> Vec<Variant> {
        let mut all = Variant::candidates(path);
        all.retain(|v| v.prefetch != 0);
        if !cold {
            all.retain(|v| v.prefetch == DEFAULT_PREFETCH);
        }
        all
    }

    /// Rows of `b` the variant prefetches ahead on `path`
    /// ([`Variant::prefetch`] steps of one row on AVX-512, of two on AVX2).
    ///
    /// The default distance, 24, was tuned on Zen 4's AVX-512 path: 24 rows
    /// of a 64-column weight panel, 6 KiB ahead. Since AVX2 reads weights in
    /// 16-column panels (benches/notes.md, "16-column weight panels on
    /// AVX2"), 24 of its rows were only 1.5 KiB ahead; on the Zen 3, 48 rows
    /// made jrdb N = 1 2.4% faster (1 thread) and left jta, traj and jrdb
    /// N = 16 level, where 96 rows made jta 1.8% slower (`plan_ab`, paired
    /// ratios; benches/notes.md, "sixth session").
    pub fn prefetch_rows(self, path: Path) -> usize {
        let rows_per_step = match path {
            Path::Avx2Fma => 2,
            Path::Avx512 | Path::Faer => 1,
        };
        usize::from(self.prefetch) * rows_per_step
    }

    /// Whether this variant exists (a tile index in range).
    pub fn is_valid(self) -> bool {
        (self.tile as usize) < TILES
    }

    /// `"6x16/pf24"`: the tile's rows × columns on `path`, and the prefetch.
    pub fn describe(self, path: Path) -> String {
        let (r, c) = tile_shape(path, self.tile);
        format!("{r}x{c}/pf{}", self.prefetch)
    }
}

impl Default for Variant {
    fn default() -> Self {
        Variant::DEFAULT
    }
}

/// `(rows, columns)` of the tile `tile` on `path` (the full-width tile; a
/// strip of at most 32 columns of AVX-512's 6 × 64 uses 8 rows; on a
/// product of weights in 16-column panels, the AVX2 path's, the 4 × 24 tile
/// is 4 × 16). The portable path has no tiles: `(0, 0)`.
pub fn tile_shape(path: Path, tile: u8) -> (usize, usize) {
    match (path, tile) {
        (Path::Avx512, 0) => (6, 64),
        (Path::Avx512, 1) => (12, 32),
        (Path::Avx512, _) => (8, 48),
        (Path::Avx2Fma, 0) => (6, 16),
        (Path::Avx2Fma, 1) => (4, 24),
        (Path::Avx2Fma, _) => (5, 16),
        (Path::Faer, _) => (0, 0),
    }
}

/// The products of one encoder layer, each of which a plan gives a variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Site {
    /// Keys and values: `x · [Wkᵀ | Wvᵀ]` (k = D, n = D each).
    KeysValues,
    /// Queries: `x · Wqᵀ` (k = D, n = D).
    Queries,
    /// Attention scores `Q_h · K_hᵀ` (k = D / heads, n = keys).
    Scores,
    /// Attention context `P · V_h` (k = keys, n = D / heads).
    Context,
    /// Out-projection with the residual (k = D, n = D).
    OutProj,
    /// Feed-forward `linear1` with ReLU (k = D, n = F).
    Ff1,
    /// Feed-forward `linear2` with the residual (k = F, n = D).
    Ff2,
}

impl Site {
    /// Every site, in the order of a layer's computation.
    pub const ALL: [Site; 7] = [
        Site::KeysValues,
        Site::Queries,
        Site::Scores,
        Site::Context,
        Site::OutProj,
        Site::Ff1,
        Site::Ff2,
    ];

    /// Short name (plan files, `inspect`).
    pub fn name(self) -> &'static str {
        match self {
            Site::KeysValues => "kv",
            Site::Queries => "q",
            Site::Scores => "scores",
            Site::Context => "context",
            Site::OutProj => "out",
            Site::Ff1 => "ff1",
            Site::Ff2 => "ff2",
        }
    }

    /// The site named `name` ([`Site::name`]).
    pub fn from_name(name: &str) -> Option<Site> {
        Site::ALL.into_iter().find(|s| s.name() == name)
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// How a layer of at most [`crate::TILE_MAX_ROWS`] query rows is spread
/// over the threads of a pool (`encoder` module docs). Longer layers always
/// run in row blocks; on one thread, and on the portable path (faer may
/// order a product by its row count), the shapes alone decide. Both give
/// the same bits on the micro-kernel paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Split {
    /// The fixed default: one team in steps with a barrier after each,
    /// every step split over columns, heads or rows (7 barriers a layer).
    #[default]
    Steps,
    /// One block of query rows per thread through the whole layer, after
    /// the keys and values in one row block per thread (2 waits a layer):
    /// fewer barriers, at the cost of shorter row tiles and every thread
    /// reading every weight.
    Rows,
    /// As [`Split::Steps`], except the feed-forward on the AVX2 path: each
    /// thread's FF1 columns, in its own scratch, are a range of FF2's depth,
    /// and FF2 runs panel by panel along the threads, each continuing the
    /// raw sums of the one before (the split-k hand-over, `encoder` module
    /// docs). No hidden activations cross between the cores and one barrier
    /// less a layer, at the cost of one panel's wait a layer: it pays when
    /// the two cores are far apart (benches/notes.md, "Issue 17, seventh
    /// session"). Elsewhere (AVX-512, portable, 1 thread) it is `Steps`.
    Handover,
}

impl Split {
    /// Every split, the default first.
    pub const ALL: [Split; 3] = [Split::Steps, Split::Rows, Split::Handover];

    /// Short name (plan files, `inspect`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Steps => "steps",
            Split::Rows => "rows",
            Split::Handover => "handover",
        }
    }

    /// The split named `name` ([`Split::name`]).
    pub fn from_name(name: &str) -> Option<Split> {
        Split::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// One variant per [`Site`] of an encoder layer, and the [`Split`] of its
/// short calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct LayerPlan {
    variants: [Variant; 7],
    split: Split,
}

impl LayerPlan {
    /// Every site on the default variant, the default split.
    pub const DEFAULT: LayerPlan = LayerPlan {
        variants: [Variant::DEFAULT; 7],
        split: Split::Steps,
    };

    /// Every site on `v` (the default split).
    pub fn uniform(v: Variant) -> LayerPlan {
        LayerPlan {
            variants: [v; 7],
            split: Split::Steps,
        }
    }

    /// How short calls of the layer are spread over threads.
    #[inline]
    pub fn split(&self) -> Split {
        self.split
    }

    /// Sets the split of short calls.
    pub fn set_split(&mut self, split: Split) {
        self.split = split;
    }

    /// This plan with `split`.
    pub fn with_split(mut self, split: Split) -> LayerPlan {
        self.split = split;
        self
    }

    /// The variant of `site`.
    #[inline]
    pub fn get(&self, site: Site) -> Variant {
        self.variants[site.index()]
    }

    /// Sets the variant of `site`.
    pub fn set(&mut self, site: Site, v: Variant) {
        self.variants[site.index()] = v;
    }
}

/// A kernel path with the variant to run each product of a layer on: what
/// the encoder layer and the attention and feed-forward kernels take. A
/// bare [`Path`] converts to it with the default plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Kernels {
    pub path: Path,
    pub plan: LayerPlan,
}

impl Kernels {
    /// The micro-kernel call of `site`.
    #[inline]
    pub fn gemm(&self, site: Site) -> Gemm {
        Gemm {
            path: self.path,
            variant: self.plan.get(site),
        }
    }
}

impl From<Path> for Kernels {
    fn from(path: Path) -> Self {
        Kernels {
            path,
            plan: LayerPlan::DEFAULT,
        }
    }
}

/// One micro-kernel call's path and variant. A bare [`Path`] converts to it
/// with the default variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gemm {
    pub path: Path,
    pub variant: Variant,
}

impl From<Path> for Gemm {
    fn from(path: Path) -> Self {
        Gemm {
            path,
            variant: Variant::DEFAULT,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Products of weights try every variant that prefetches; attention's
    /// (hot `b`) only the tile shapes at the default prefetch distance; the
    /// default first in both.
    #[test]
    fn hot_products_time_the_tile_shapes_only() {
        for path in [Path::Avx512, Path::Avx2Fma, Path::Faer] {
            let (cold, hot) = (
                Variant::candidates_for(path, true),
                Variant::candidates_for(path, false),
            );
            let prefetching: Vec<Variant> = Variant::candidates(path)
                .into_iter()
                .filter(|v| v.prefetch != 0)
                .collect();
            assert_eq!(cold, prefetching);
            assert_eq!(cold[0], Variant::DEFAULT);
            assert_eq!(hot[0], Variant::DEFAULT);
            assert!(hot
                .iter()
                .all(|v| v.prefetch == DEFAULT_PREFETCH && cold.contains(v)));
            let tiles = if path == Path::Faer { 1 } else { TILES };
            assert_eq!(hot.len(), tiles, "{path:?}");
        }
    }
}
