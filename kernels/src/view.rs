//! Views over the caller's row-major slices, the kernels' arguments: plain
//! `Copy` structs of a slice (or pointer) and a row stride, so that a call
//! names what each operand is instead of passing its parts one by one.

/// Rows of a row-major matrix: row `i` starts at `data[i · rs]`.
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a> {
    pub data: &'a [f32],
    pub rs: usize,
}

impl<'a> Rows<'a> {
    /// Rows `rs` apart in `data`.
    #[inline]
    pub const fn new(data: &'a [f32], rs: usize) -> Self {
        Rows { data, rs }
    }
}

/// Writable rows of a row-major matrix: row `i` starts at `data[i · rs]`.
#[derive(Debug)]
pub struct RowsMut<'a> {
    pub data: &'a mut [f32],
    pub rs: usize,
}

impl<'a> RowsMut<'a> {
    /// Rows `rs` apart in `data`.
    #[inline]
    pub fn new(data: &'a mut [f32], rs: usize) -> Self {
        RowsMut { data, rs }
    }
}

/// Rows behind a raw pointer, row `i` at `ptr + i · rs`: one thread's block
/// of a matrix whose other blocks other threads write at the same time (a
/// `&mut` slice of the block's span would alias theirs). Whoever builds one
/// answers for the block being valid and exclusive.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RawRows {
    pub(crate) ptr: *mut f32,
    pub(crate) rs: usize,
}

impl RawRows {
    /// The rows of `rows`' slice (valid and exclusive while it is borrowed).
    #[inline]
    pub(crate) fn of(rows: RowsMut<'_>) -> Self {
        RawRows {
            ptr: rows.data.as_mut_ptr(),
            rs: rows.rs,
        }
    }
}

/// The shape of a product `out[m × n] = a[m × k] · b[k × n]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shape {
    pub(crate) m: usize,
    pub(crate) k: usize,
    pub(crate) n: usize,
}
