//! The footprint's count bounds what a batch really allocates, and a size that does not fit is
//! refused with the field, the bytes and the memory named.

use crate::footprint::{self, Observed};
use crate::{OwnedBuffers, SimConfig, SimModel, VecEnv};
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting the bytes live on each thread and their peak, so that a test
/// can measure what it allocates itself while other tests run on other threads.
struct Counting;

thread_local! {
    static LIVE: Cell<u64> = const { Cell::new(0) };
    static PEAK: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is passed on to `System` unchanged, which upholds `GlobalAlloc`'s contract;
// the bookkeeping only touches const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let live = LIVE.get() + layout.size() as u64;
        LIVE.set(live);
        PEAK.set(PEAK.get().max(live));
        // SAFETY: the caller's layout is passed on as given.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.set(LIVE.get().saturating_sub(layout.size() as u64));
        // SAFETY: `ptr` came from `System.alloc` with this layout (every allocation goes there).
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// The peak of bytes live on this thread while `f` runs, above what was live before it.
fn peak_during<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = LIVE.get();
    PEAK.set(before);
    let value = f();
    (value, PEAK.get() - before)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn the_count_bounds_what_a_batch_allocates(
        num_envs in 1u64..96,
        width in 1u32..160,
        height in 1u32..120,
        obstacles in 0u32..200,
        noise in any::<bool>(),
        state in any::<bool>(),
        depth in any::<bool>(),
    ) {
        let mut config = SimConfig::default();
        config.camera.width_px = width;
        config.camera.height_px = height;
        config.obstacles.count = obstacles;
        if !noise {
            config.camera.noise = Default::default();
        }
        let observed = Observed { state, depth };
        let counted = footprint::batch_bytes(&config, num_envs, observed);
        let (_batch, peak) = peak_during(|| {
            let model = SimModel::new(config).expect("a valid config");
            let envs = VecEnv::new(model, num_envs as usize, 7);
            let buffers = OwnedBuffers::new(&envs, state, depth);
            (envs, buffers)
        });
        prop_assert!(peak <= counted, "allocated {peak} bytes, counted {counted}");
    }
}

#[test]
fn a_size_past_the_memory_is_refused_with_its_field_and_bytes() {
    let config = SimConfig::default();
    let needed = footprint::batch_bytes(&config, 1_000_000_000, Observed { state: true, depth: false });
    assert!(needed > 100_000_000_000, "a billion environments count {needed} bytes");
    let error = footprint::check_fits("num_envs", 1_000_000_000u64, needed, 8_000_000_000).unwrap_err().to_string();
    assert!(error.contains("`num_envs` = 1000000000") && error.contains("8.0 GB available"), "{error}");
    assert!(!error.contains('\n'), "{error}");
    assert_eq!(footprint::check_fits("num_envs", 64u64, 1_000, 8_000_000_000).unwrap(), 64);
    // Sizes whose product leaves u64 saturate instead of overflowing.
    assert_eq!(footprint::batch_bytes(&config, u64::MAX, Observed { state: true, depth: true }), u64::MAX);
}
