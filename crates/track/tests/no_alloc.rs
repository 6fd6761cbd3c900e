//! `PadTracker::step` and `KalmanFilter::predict/update/nis` must not touch the heap.
//!
//! Its own test binary so the counting allocator sees only this thread's work.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::{FRAME_10HZ_NS, gated_tracker, moving_pad, obs};
use nalgebra::{SMatrix, SVector};
use track::{KalmanFilter, ReferenceKalman};

struct CountingAlloc;

thread_local! {
    // Const-initialised and drop-free, so touching it from inside the allocator is safe.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as our caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations_during(f: impl FnOnce()) -> u64 {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

#[test]
fn hot_paths_do_not_allocate() {
    let mut tracker = gated_tracker();
    let mut target = moving_pad(1);
    // Inputs prepared outside the measured region.
    let frames: Vec<_> = (0..500u64)
        .map(|k| {
            let t_ns = k * FRAME_10HZ_NS;
            let mut z = target.measure(k as f64 * 0.1);
            match k % 10 {
                3 => z[0] += 300.0,   // gated out
                5 => z[1] = f64::NAN, // invalid
                7 => z[2] = -1.0,     // invalid
                _ => {}
            }
            let t_ns = if k % 13 == 0 {
                t_ns.saturating_sub(1)
            } else {
                t_ns
            };
            (t_ns, (k % 4 != 1).then(|| obs(t_ns, z)))
        })
        .collect();
    let mut kf = KalmanFilter::<10, 5>::new(
        SVector::zeros(),
        SMatrix::identity(),
        SMatrix::identity(),
        SMatrix::<f64, 5, 10>::identity(),
        SMatrix::identity() * 1e-3,
        SMatrix::identity() * 1e-2,
    )
    .unwrap();
    let z = SVector::<f64, 5>::repeat(1.0);
    let bad = SVector::<f64, 5>::repeat(f64::NAN);

    let n = allocations_during(|| {
        for (t_ns, o) in &frames {
            std::hint::black_box(tracker.step(*t_ns, o.as_ref()));
        }
        tracker.step(u64::MAX, None);
        tracker.reset();
        for _ in 0..100 {
            kf.predict().unwrap();
            std::hint::black_box(kf.nis(&z).unwrap());
            std::hint::black_box(kf.update(&z).unwrap());
            std::hint::black_box(kf.update(&bad).unwrap_err());
        }
    });
    assert_eq!(n, 0, "{n} heap allocations on the hot path");
    assert!(tracker.stats().frames == 0, "reset clears stats");

    // The counter works: the DMatrix reference allocates on every step.
    let mut reference = ReferenceKalman::paper(0.1);
    let n = allocations_during(|| {
        reference.predict();
        reference.update(&[1.0; 5]).unwrap();
    });
    assert!(n > 0);
}
