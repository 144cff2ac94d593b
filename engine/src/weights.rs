//! The weights file: memory-mapped (or read into memory) safetensors, with
//! zero-copy `&[f32]` views where a tensor's data is 4-byte aligned and one
//! aligned copy where it is not.
//!
//! Blocks take their tensors through [`Loader`], by name, with the shape they
//! expect; the loader remembers which names were claimed, so after every block
//! has loaded, anything left over is an unexpected tensor.

use crate::error::{Error, Result};
use safetensors::tensor::{Dtype, Metadata, SafeTensors};
use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::path::Path;

/// How the file's bytes are held.
enum Storage {
    /// The file mapped read-only. Hazard: if another process truncates or
    /// rewrites the file while it is mapped, reads may see the new bytes or
    /// fault (SIGBUS). Replace weights files by renaming a new file into place
    /// (the old mapping keeps the old inode), or load with [`LoadMode::Memory`].
    Mapped(memmap2::Mmap),
    /// The file read into a heap buffer; `Vec<f32>` so its start is 4-byte aligned.
    Memory { buf: Vec<f32>, len: usize },
}

impl Storage {
    fn bytes(&self) -> &[u8] {
        match self {
            Storage::Mapped(map) => map,
            Storage::Memory { buf, len } => &bytemuck::cast_slice(buf)[..*len],
        }
    }
}

/// Where a tensor's f32 values are: in the file bytes, or in the aligned copy.
#[derive(Debug, Clone, Copy)]
pub(crate) enum TensorRef {
    Mapped { byte_start: usize, len: usize },
    Owned { start: usize, len: usize },
}

/// How [`crate::Model::load_with`] holds the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LoadMode {
    /// Memory-map the file (default: nothing is copied, pages are shared between processes).
    #[default]
    Map,
    /// Read the whole file into memory: immune to the file being replaced while in use.
    Memory,
}

/// Floats per cache line: every owned tensor starts on a 64-byte boundary.
const LINE: usize = 16;

/// The loaded bytes plus the aligned copies of misaligned tensors.
pub(crate) struct Weights {
    storage: Storage,
    /// The owned tensors (transposed weights, aligned copies), built here
    /// while loading. [`Loader::finish`] moves them to `owned_map` or, if
    /// that fails, re-homes them here from `owned[owned_base]` on, on a
    /// 64-byte boundary (an allocation is only 16-byte aligned, and a weight
    /// panel row of 64 floats off a line boundary is five lines for four,
    /// each of the micro-kernel's 64-byte loads split across two).
    owned: Vec<f32>,
    owned_base: usize,
    /// The owned tensors' final home, from float `.1` on: an anonymous
    /// mapping whose data starts on a 2 MiB boundary, advised for
    /// transparent huge pages (Linux). Every prediction streams all the
    /// transposed weights (11.8 MB at the paper's widths: some 2900 pages of
    /// 4 KiB, about a core's whole second-level TLB; six pages of 2 MiB).
    owned_map: Option<(memmap2::MmapMut, usize)>,
    /// Number of tensors served by the aligned copy (reported by `inspect`).
    pub(crate) copied_tensors: usize,
    /// Values in the load-time transposed copies of the encoder layers' linear weights.
    pub(crate) transposed_values: usize,
}

impl Weights {
    /// The f32 values of a tensor claimed through the loader.
    #[inline]
    pub(crate) fn get(&self, r: TensorRef) -> &[f32] {
        match r {
            TensorRef::Mapped { byte_start, len } => {
                let bytes = &self.storage.bytes()[byte_start..byte_start + 4 * len];
                // Alignment and length were checked when the reference was made.
                bytemuck::cast_slice(bytes)
            }
            TensorRef::Owned { start, len } => match &self.owned_map {
                Some((map, base)) => {
                    let start = base + start;
                    &bytemuck::cast_slice::<u8, f32>(&map[..])[start..start + len]
                }
                None => {
                    let start = self.owned_base + start;
                    &self.owned[start..start + len]
                }
            },
        }
    }

    pub(crate) fn is_mapped(&self) -> bool {
        matches!(self.storage, Storage::Mapped(_))
    }
}

/// Description of one tensor for `inspect`.
#[derive(Debug, Clone)]
pub struct TensorInfo {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: String,
    /// True when the data is used in place (not copied).
    pub zero_copy: bool,
}

/// Parses the file and hands tensors to the blocks that claim them.
pub(crate) struct Loader {
    weights: Weights,
    data_start: usize,
    infos: HashMap<String, TensorEntry>,
    claimed: HashSet<String>,
    pub(crate) table: Vec<TensorInfo>,
}

impl Loader {
    pub(crate) fn open(path: &Path, mode: LoadMode) -> Result<(Loader, HashMap<String, String>)> {
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        // Checked before opening: opening a FIFO for reading would block.
        let meta = std::fs::metadata(path).map_err(io)?;
        if meta.is_dir() {
            return Err(io(std::io::Error::other("is a directory")));
        }
        if !meta.is_file() {
            // A FIFO or device would block or never end; only regular files are weights.
            return Err(io(std::io::Error::other("not a regular file")));
        }
        if meta.len() == 0 {
            return Err(Error::Format("the file is empty (0 bytes)".into()));
        }
        let file = File::open(path).map_err(io)?;
        let storage = match mode {
            LoadMode::Map => {
                // SAFETY: the mapping is read-only and the engine never writes
                // through it. The remaining hazard, another process modifying
                // the file while it is mapped, is documented on `Storage::Mapped`
                // and avoided by `LoadMode::Memory`.
                let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
                Storage::Mapped(map)
            }
            LoadMode::Memory => {
                use std::io::Read;
                let len = usize::try_from(meta.len())
                    .map_err(|_| Error::Format("file too large for this platform".into()))?;
                let mut buf = vec![0f32; len.div_ceil(4)];
                let mut file = file;
                file.read_exact(&mut bytemuck::cast_slice_mut(&mut buf)[..len])
                    .map_err(io)?;
                Storage::Memory { buf, len }
            }
        };
        let (header_len, metadata) = SafeTensors::read_metadata(storage.bytes())
            .map_err(|e| Error::Format(describe_safetensors_error(&e, storage.bytes())))?;
        let data_start = 8 + header_len;
        let md = metadata.metadata().clone().unwrap_or_default();
        let infos = collect_infos(&metadata);
        let weights = Weights {
            storage,
            owned: Vec::new(),
            owned_base: 0,
            owned_map: None,
            copied_tensors: 0,
            transposed_values: 0,
        };
        Ok((
            Loader {
                weights,
                data_start,
                infos,
                claimed: HashSet::new(),
                table: Vec::new(),
            },
            md,
        ))
    }

    /// Claims tensor `name`, which must be F32 of exactly `shape` and finite.
    pub(crate) fn tensor(&mut self, name: &str, shape: &[usize]) -> Result<TensorRef> {
        let Some((dtype, found, (begin, end))) = self.infos.get(name) else {
            return Err(Error::MissingTensor {
                name: name.to_string(),
                expected_shape: shape.to_vec(),
            });
        };
        if *dtype != Dtype::F32 {
            return Err(Error::TensorDtype {
                name: name.to_string(),
                found: format!("{dtype:?}"),
            });
        }
        if found.as_slice() != shape {
            return Err(Error::TensorShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                found: found.clone(),
            });
        }
        let len: usize = shape.iter().product();
        let byte_start = self.data_start + begin;
        let bytes = &self.weights.storage.bytes()[byte_start..self.data_start + end];
        let reference = match bytemuck::try_cast_slice::<u8, f32>(bytes) {
            Ok(values) => {
                check_finite(name, values)?;
                TensorRef::Mapped { byte_start, len }
            }
            Err(_) => {
                // Misaligned data: the one aligned copy.
                let start = self.weights.owned.len().next_multiple_of(LINE);
                self.weights.owned.resize(start, 0.0);
                self.weights.owned.extend(
                    bytes
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
                check_finite(name, &self.weights.owned[start..])?;
                self.weights.copied_tensors += 1;
                TensorRef::Owned { start, len }
            }
        };
        self.table.push(TensorInfo {
            name: name.to_string(),
            shape: shape.to_vec(),
            dtype: "F32".into(),
            zero_copy: matches!(reference, TensorRef::Mapped { .. }),
        });
        self.claimed.insert(name.to_string());
        Ok(reference)
    }

    /// Claims the linear weight `name` (`[n × k]`, checked as [`Loader::tensor`])
    /// and also returns its transpose `[k × n]`, made once here: the GEMM
    /// reads that layout in place instead of re-packing the weights on every
    /// call. This load-time copy (one per linear weight of the encoder
    /// layers) is the engine's only copy of weights besides the aligned copy.
    pub(crate) fn linear_transposed(
        &mut self,
        name: &str,
        n: usize,
        k: usize,
    ) -> Result<(TensorRef, TensorRef)> {
        let original = self.tensor(name, &[n, k])?;
        let values = self.weights.get(original).to_vec();
        let start = self.owned_slot(n * k);
        transmotion_kernels::transpose(&mut self.weights.owned[start..], &values, n, k);
        self.weights.transposed_values += n * k;
        Ok((original, TensorRef::Owned { start, len: n * k }))
    }

    /// [`Loader::linear_transposed`] for a packed in-projection `[3d × d]`:
    /// `Wqᵀ`, `Wkᵀ`, `Wvᵀ` each in the kernels' transposed layout
    /// (`transmotion_kernels::transpose_in_proj`).
    pub(crate) fn in_proj_transposed(
        &mut self,
        name: &str,
        d: usize,
    ) -> Result<(TensorRef, TensorRef)> {
        let original = self.tensor(name, &[3 * d, d])?;
        let values = self.weights.get(original).to_vec();
        let len = 3 * d * d;
        let start = self.owned_slot(len);
        transmotion_kernels::transpose_in_proj(&mut self.weights.owned[start..], &values, d);
        self.weights.transposed_values += len;
        Ok((original, TensorRef::Owned { start, len }))
    }

    /// Appends `len` zeros to the owned buffer, from the next multiple of
    /// [`LINE`] floats on; returns where they start.
    fn owned_slot(&mut self, len: usize) -> usize {
        let start = self.weights.owned.len().next_multiple_of(LINE);
        self.weights.owned.resize(start + len, 0.0);
        start
    }

    /// Fails on any tensor no block claimed; returns the weights.
    pub(crate) fn finish(self) -> Result<(Weights, Vec<TensorInfo>)> {
        let mut extra: Vec<&String> = self
            .infos
            .keys()
            .filter(|name| !self.claimed.contains(*name))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(Error::UnexpectedTensor {
                name: (*name).clone(),
            });
        }
        let mut weights = self.weights;
        if !weights.owned.is_empty() {
            match huge_page_home(&weights.owned) {
                Some(home) => {
                    weights.owned_map = Some(home);
                    weights.owned = Vec::new();
                }
                None => weights.home_in_vec(),
            }
        }
        Ok((weights, self.table))
    }
}

impl Weights {
    /// The owned tensors' values (from float 0 of the owned slots), wherever
    /// they live now.
    fn owned_values(&self) -> &[f32] {
        match &self.owned_map {
            Some((map, base)) => &bytemuck::cast_slice::<u8, f32>(&map[..])[*base..],
            None => &self.owned[self.owned_base..],
        }
    }

    /// Moves the owned tensors into a Vec that is not resized again, the
    /// first of them on a 64-byte boundary (each later one starts a
    /// multiple of `LINE` floats after it, see `Loader::owned_slot`): their
    /// home when no anonymous mapping can be made.
    fn home_in_vec(&mut self) {
        let values = self.owned_values();
        let len = values.len();
        let mut home = Vec::with_capacity(len + LINE - 1);
        let misalign = home.as_ptr() as usize % (4 * LINE);
        let base = (4 * LINE - misalign) % (4 * LINE) / 4;
        home.resize(base, 0.0);
        home.extend_from_slice(values);
        debug_assert!((home.as_ptr().wrapping_add(base) as usize).is_multiple_of(4 * LINE));
        self.owned = home;
        self.owned_base = base;
        self.owned_map = None;
    }
}

/// Transparent huge pages are this large (x86-64, and the usual aarch64 configuration).
const HUGE_PAGE: usize = 2 << 20;

/// `values` copied into an anonymous mapping, starting on a [`HUGE_PAGE`]
/// boundary (the mapping is one huge page longer than the data; the pages
/// before the start are never touched, so never backed), advised for huge
/// pages on Linux: the mapping and the float offset of the data in it.
/// None if the mapping cannot be made; the advice is only a hint (the
/// kernel may have THP off, or no huge page free), so its failure is not
/// one.
fn huge_page_home(values: &[f32]) -> Option<(memmap2::MmapMut, usize)> {
    let bytes = 4 * values.len();
    let mut map = memmap2::MmapMut::map_anon(bytes + HUGE_PAGE).ok()?;
    #[cfg(target_os = "linux")]
    let _ = map.advise(memmap2::Advice::HugePage);
    let skip = (HUGE_PAGE - map.as_ptr() as usize % HUGE_PAGE) % HUGE_PAGE;
    let data = bytemuck::try_cast_slice_mut::<u8, f32>(&mut map[skip..skip + bytes]).ok()?;
    data.copy_from_slice(values);
    Some((map, skip / 4))
}

/// A tensor's dtype, shape and data offsets as the header gives them.
type TensorEntry = (Dtype, Vec<usize>, (usize, usize));

fn collect_infos(metadata: &Metadata) -> HashMap<String, TensorEntry> {
    metadata
        .tensors()
        .into_iter()
        .map(|(name, info)| (name, (info.dtype, info.shape.clone(), info.data_offsets)))
        .collect()
}

fn check_finite(name: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFiniteWeight {
            name: name.to_string(),
            index,
        }),
        None => Ok(()),
    }
}

/// One line saying what is wrong with the file. safetensors does not say
/// which tensor has an inconsistent size, so for those errors the header is
/// read again here to name it.
fn describe_safetensors_error(e: &safetensors::SafeTensorError, bytes: &[u8]) -> String {
    use safetensors::SafeTensorError as E;
    match e {
        E::HeaderTooSmall => "shorter than the 8-byte header length".into(),
        E::HeaderTooLarge => format!(
            "header length {} is absurdly large (the limit is 100 MB)",
            header_len_field(bytes).unwrap_or(0)
        ),
        E::InvalidHeaderLength => format!(
            "header length {} runs past the end of the {}-byte file",
            header_len_field(bytes).unwrap_or(0),
            bytes.len()
        ),
        E::InvalidHeader(_) => "header is not UTF-8".into(),
        E::InvalidHeaderDeserialization(err) => {
            format!("header is not a valid JSON tensor table ({err})")
        }
        E::MetadataIncompleteBuffer => {
            let (n, data) = header_len_field(bytes)
                .map(|n| (n, bytes.len() as u64 - 8 - n))
                .unwrap_or((0, 0));
            let end = find_tensor_problem(bytes)
                .and_then(|p| p.data_end)
                .map(|e| format!("the tensor offsets end at byte {e} of the data section"))
                .unwrap_or_else(|| "the tensor offsets disagree with it".into());
            format!(
                "the data section holds {data} bytes after the {n}-byte header but {end} \
                 (truncated or padded file)"
            )
        }
        E::InvalidOffset(_) | E::TensorInvalidInfo | E::ValidationOverflow | E::MisalignedSlice => {
            match find_tensor_problem(bytes).and_then(|p| p.problem) {
                Some(problem) => problem,
                None => format!("invalid tensor table ({e})"),
            }
        }
        other => format!("{other}"),
    }
}

fn header_len_field(bytes: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?))
}

struct TableProblem {
    /// The first tensor whose entry is inconsistent, and how.
    problem: Option<String>,
    /// Where the last tensor's data ends (relative to the data section).
    data_end: Option<usize>,
}

/// Re-checks the tensor table as safetensors does (sorted by offsets, each
/// tensor starting where the previous ends, sizes matching dtype × shape),
/// naming the first tensor that breaks a rule.
fn find_tensor_problem(bytes: &[u8]) -> Option<TableProblem> {
    use safetensors::tensor::TensorInfo;
    let n = usize::try_from(header_len_field(bytes)?).ok()?;
    let header = std::str::from_utf8(bytes.get(8..8usize.checked_add(n)?)?).ok()?;
    let table: serde_json::Map<String, serde_json::Value> = serde_json::from_str(header).ok()?;
    let mut infos: Vec<(String, TensorInfo)> = table
        .into_iter()
        .filter(|(name, _)| name != "__metadata__")
        .filter_map(|(name, v)| Some((name, serde_json::from_value(v).ok()?)))
        .collect();
    infos.sort_by_key(|(_, info)| info.data_offsets);
    let mut start = 0;
    for (name, info) in &infos {
        let (b, e) = info.data_offsets;
        let problem = if b != start {
            Some(format!(
                "tensor `{name}` data_offsets [{b}, {e}] start at {b}, but the previous tensor \
                 ends at {start} (overlapping, out-of-order or gapped offsets)"
            ))
        } else if e < b {
            Some(format!(
                "tensor `{name}` data_offsets [{b}, {e}] end before they begin"
            ))
        } else {
            let bits = info
                .shape
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .and_then(|elements| elements.checked_mul(info.dtype.bitsize()));
            match bits {
                None => Some(format!(
                    "tensor `{name}` shape {:?} overflows the address space",
                    info.shape
                )),
                Some(bits) if bits % 8 != 0 => Some(format!(
                    "tensor `{name}` {:?} {:?} does not fill a whole number of bytes",
                    info.dtype, info.shape
                )),
                Some(bits) if e - b != bits / 8 => Some(format!(
                    "tensor `{name}` data_offsets [{b}, {e}] hold {} bytes, but {:?} {:?} needs {}",
                    e - b,
                    info.dtype,
                    info.shape,
                    bits / 8
                )),
                Some(_) => None,
            }
        };
        if problem.is_some() {
            return Some(TableProblem {
                problem,
                data_end: None,
            });
        }
        start = e;
    }
    Some(TableProblem {
        problem: None,
        data_end: Some(start),
    })
}

#[cfg(test)]
mod tests {
    use crate::Model;

    /// Every panel row of every transposed weight starts on a cache line:
    /// the tensors start on 64-byte boundaries and the rows of a 64-column
    /// panel are 256 bytes long.
    #[test]
    fn transposed_weights_start_on_cache_lines() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures");
        for name in ["jrdb-full", "jta-tiny", "traj-full"] {
            let model = Model::load(dir.join(format!("{name}.weights.safetensors"))).unwrap();
            let layers = model
                .cmt
                .stack()
                .layers()
                .iter()
                .chain(model.st.stack().layers());
            let mut checked = 0;
            for layer in layers {
                for t in layer.transposed(&model.weights) {
                    assert_eq!(t.as_ptr() as usize % 64, 0, "{name}: a transposed weight");
                    checked += 1;
                }
            }
            assert!(checked >= 8, "{name}: {checked} tensors");
            // On Linux (anonymous mappings always work there) the owned
            // tensors live in the mapping, from a 2 MiB boundary on.
            #[cfg(target_os = "linux")]
            {
                let (map, base) = model.weights.owned_map.as_ref().expect("the mapped home");
                assert_eq!((map.as_ptr() as usize + 4 * base) % super::HUGE_PAGE, 0);
            }
        }
    }

    /// Where no mapping can be made, the fallback home keeps the alignment.
    #[test]
    fn the_fallback_home_is_line_aligned_too() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures");
        let path = dir.join("jrdb-full.weights.safetensors");
        let mapped = Model::load(&path).unwrap();
        let mut fallback = Model::load(&path).unwrap();
        fallback.weights.home_in_vec();
        assert!(fallback.weights.owned_map.is_none());
        let layers = |m: &Model| {
            m.cmt
                .stack()
                .layers()
                .iter()
                .chain(m.st.stack().layers())
                .flat_map(|l| l.transposed(&m.weights))
                .map(|t| t.to_vec())
                .collect::<Vec<_>>()
        };
        for layer in fallback
            .cmt
            .stack()
            .layers()
            .iter()
            .chain(fallback.st.stack().layers())
        {
            for t in layer.transposed(&fallback.weights) {
                assert_eq!(t.as_ptr() as usize % 64, 0);
            }
        }
        assert!(
            layers(&mapped) == layers(&fallback),
            "same values in both homes"
        );
    }
}
