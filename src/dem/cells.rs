//! Particle state that the step updates in place while other chunks read it.
//!
//! The in-place step (see `passes` in the parent module) writes a chunk's velocities, spins
//! and positions over the ones it read, while the contact stages of other chunks, on other
//! threads, read the state of their partners. Rust's borrows cannot say "this thread writes
//! these slots, that one reads those", so the arrays are viewed as slices of
//! [`ChunkCell`]s, which permit shared mutation like `Cell`, and the absence of data races
//! rests on the order of the passes instead:
//!
//! - the contact stage of a chunk reads its own particles and higher slots (half list:
//!   an entry sits under its lower particle), and writes no particle state;
//! - a chunk's integration writes only its own particles, after its contact stage and
//!   after the contact stages of every chunk that reads it (its `sources`): right after
//!   the last of them if all are in the same block (on this thread), else after every
//!   contact stage (the second pass of `passes`) or, in the team's in-place steps, after
//!   the lower threads have published that their boundary chunks are done
//!   (`BlockSchedule`); the next step's contact stages start after a barrier.
//!
//! So no element is written while another thread reads or writes it, and no contact
//! stage reads a value written in the same step: results are the ones of the
//! double-buffered step, bitwise (tests/dem_gas.rs `in_place_steps_match_double_buffered`).
//!
//! The neighbour rebuild (`neighbor::NeighborList::rebuild_live`) uses the same cells for
//! what its team's threads hand each other between barriers (each thread's carried
//! springs, the chunks, their lists of targets), with the same rule: written by one
//! thread between two barriers, read by others only after.

use std::cell::UnsafeCell;

/// One value of a particle array, written in place by the chunk that owns it.
#[repr(transparent)]
pub(super) struct ChunkCell<T>(UnsafeCell<T>);

// SAFETY: the passes of the parent module never access one element from two threads
// unless both only read it (module documentation); the cells are private to the DEM.
unsafe impl<T: Send> Sync for ChunkCell<T> {}

impl<T> ChunkCell<T> {
    pub(super) fn new(value: T) -> Self {
        Self(UnsafeCell::new(value))
    }

    pub(super) fn into_inner(self) -> T {
        self.0.into_inner()
    }

    /// View a uniquely borrowed slice as cells (the layout is the same: `repr(transparent)`
    /// over `UnsafeCell<T>`, which has the layout of `T`).
    pub(super) fn from_mut(slice: &mut [T]) -> &[ChunkCell<T>] {
        // SAFETY: same layout, and the unique borrow is held for the cells' lifetime
        unsafe { &*(slice as *mut [T] as *const [ChunkCell<T>]) }
    }

    /// The value, to change in place (a chunk of the list in its contact stage).
    ///
    /// # Safety
    /// No other reference to the value is in use while the returned one is.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    pub(super) unsafe fn as_mut(&self) -> &mut T {
        &mut *self.0.get()
    }

    /// # Safety
    /// Nobody changes the value while the returned reference is in use.
    #[inline(always)]
    pub(super) unsafe fn as_ref(&self) -> &T {
        &*self.0.get()
    }
}

impl<T: Copy> ChunkCell<T> {
    #[inline(always)]
    pub(super) fn get(&self) -> T {
        // SAFETY: no other thread writes this element now (module documentation)
        unsafe { *self.0.get() }
    }

    #[inline(always)]
    pub(super) fn set(&self, value: T) {
        // SAFETY: no other thread reads or writes this element now (module documentation)
        unsafe { *self.0.get() = value }
    }
}

/// The coordinates of a run of `Vector3` cells as one flat slice (x0, y0, z0, x1, ...), for
/// loops that treat every coordinate alike and so vectorize.
///
/// # Safety
/// No other reference to any of the cells' values is in use while the returned slice is.
#[allow(clippy::mut_from_ref)]
pub(super) unsafe fn coordinates_mut(cells: &[ChunkCell<nalgebra::Vector3<f64>>]) -> &mut [f64] {
    // a Vector3<f64> is three consecutive f64 (nalgebra's array storage), and a cell has
    // the layout of its value
    const _: () = assert!(std::mem::size_of::<nalgebra::Vector3<f64>>() == 24);
    const _: () = assert!(std::mem::align_of::<nalgebra::Vector3<f64>>() == 8);
    std::slice::from_raw_parts_mut(cells.as_ptr() as *mut f64, cells.len() * 3)
}

/// The values of a run of cells as a plain slice, to read.
///
/// # Safety
/// Nobody writes any of the cells' values while the returned slice is in use.
pub(super) unsafe fn values<T>(cells: &[ChunkCell<T>]) -> &[T] {
    std::slice::from_raw_parts(cells.as_ptr() as *const T, cells.len())
}

/// [`values`], to write.
///
/// # Safety
/// No other reference to any of the cells' values is in use while the returned slice is.
#[allow(clippy::mut_from_ref)]
pub(super) unsafe fn values_mut<T>(cells: &[ChunkCell<T>]) -> &mut [T] {
    std::slice::from_raw_parts_mut(cells.as_ptr() as *mut T, cells.len())
}

/// [`coordinates_mut`], to read.
///
/// # Safety
/// Nobody writes any of the cells' values while the returned slice is in use.
pub(super) unsafe fn coordinates(cells: &[ChunkCell<nalgebra::Vector3<f64>>]) -> &[f64] {
    std::slice::from_raw_parts(cells.as_ptr() as *const f64, cells.len() * 3)
}
