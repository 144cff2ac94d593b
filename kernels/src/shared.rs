//! A buffer several threads of one fork-join step write at once, each its
//! own disjoint set of elements (the transposed keys of a block of rows,
//! column blocks of a matrix), which `&mut` slices cannot express when the
//! parts interleave in memory.

use std::marker::PhantomData;

/// A `&mut [f32]` shared by the threads of one step. Every access is
/// bounds-checked; what the type cannot check, and each `unsafe` accessor's
/// caller promises, is that no element is reached by two threads at once
/// unless all of them only read it.
pub struct SharedMut<'a> {
    ptr: *mut f32,
    len: usize,
    _slice: PhantomData<&'a mut [f32]>,
}

// SAFETY: the pointer comes from a `&'a mut [f32]` held for `'a`; the
// accessors' contracts forbid two threads from racing on one element.
unsafe impl Send for SharedMut<'_> {}
// SAFETY: as above.
unsafe impl Sync for SharedMut<'_> {}

impl<'a> SharedMut<'a> {
    /// Shares `data` for `'a`.
    pub fn new(data: &'a mut [f32]) -> Self {
        SharedMut {
            ptr: data.as_mut_ptr(),
            len: data.len(),
            _slice: PhantomData,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    #[inline]
    fn check(&self, start: usize, len: usize) {
        assert!(
            start.checked_add(len).is_some_and(|end| end <= self.len),
            "SharedMut: {start}..+{len} out of bounds of {}",
            self.len
        );
    }

    /// Writes element `i`.
    ///
    /// # Safety
    ///
    /// No other thread accesses element `i` during this step.
    #[inline]
    pub unsafe fn write(&self, i: usize, v: f32) {
        self.check(i, 1);
        // SAFETY: in bounds (checked); exclusive by the caller's contract.
        unsafe { *self.ptr.add(i) = v }
    }

    /// Reads element `i`.
    ///
    /// # Safety
    ///
    /// No other thread writes element `i` during this step.
    #[inline]
    pub unsafe fn read(&self, i: usize) -> f32 {
        self.check(i, 1);
        // SAFETY: in bounds (checked); no concurrent writer by the contract.
        unsafe { *self.ptr.add(i) }
    }

    /// Elements `start..start + len`, writable.
    ///
    /// # Safety
    ///
    /// While the slice lives no other thread accesses those elements.
    #[inline]
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn slice_mut(&self, start: usize, len: usize) -> &'a mut [f32] {
        self.check(start, len);
        // SAFETY: in bounds (checked); exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }

    /// Elements `start..start + len`, read-only.
    ///
    /// # Safety
    ///
    /// While the slice lives no thread writes those elements.
    #[inline]
    pub unsafe fn slice(&self, start: usize, len: usize) -> &'a [f32] {
        self.check(start, len);
        // SAFETY: in bounds (checked); no writer by the caller's contract.
        unsafe { std::slice::from_raw_parts(self.ptr.add(start), len) }
    }

    /// A raw pointer to element `start` for a strided write of `span`
    /// elements from there (a micro-kernel's output block).
    ///
    /// # Safety
    ///
    /// Of the `span` elements, the ones the caller writes through the
    /// pointer are accessed by no other thread during this step, and the
    /// caller writes nothing the others read.
    #[inline]
    pub unsafe fn ptr_for(&self, start: usize, span: usize) -> *mut f32 {
        self.check(start, span);
        // SAFETY: in bounds (checked).
        unsafe { self.ptr.add(start) }
    }
}
