//! This CPU's arithmetic peak, measured in the same run as what is compared with it: a loop of
//! fused multiply-adds on the widest `f32` vectors the CPU has, as many independent chains as
//! hide the instruction's latency (4 cycles, 2 issued per cycle on today's cores: at least 8), on
//! each of `threads` threads at once. The widest is what the kernels reach too: burn's flex
//! backend multiplies matrices with the gemm crate, which picks its AVX-512 kernels at run time
//! where the CPU has them, although this build targets AVX2 (`x86-64-v3`); a peak of AVX2's
//! 8 lanes would then be half of what they can do.

use std::hint::black_box;
use std::time::{Duration, Instant};

use wide::f32x8;

/// Independent accumulators per thread: 8 hide an FMA's latency of 4 cycles on two ports; more
/// leave slack for a core that issues faster, and 12 still fit AVX2's 16 vector registers.
const CHAINS: usize = 12;
/// FMAs per chain between two looks at the clock.
const ROUND: usize = 4096;

/// The vectors the peak is measured with.
pub fn vector() -> &'static str {
    if has_avx512() { "AVX-512, 16 lanes" } else { "8 lanes (AVX2 in this build)" }
}

/// FLOP/s of fused multiply-adds summed over `threads` threads running at once, the best of 3
/// repetitions of `budget` each.
pub fn fma_flops(threads: usize, budget: Duration) -> f64 {
    let at_once = || {
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads).map(|_| s.spawn(|| one_thread(budget))).collect();
            handles.into_iter().map(|h| h.join().expect("the FMA loop does not panic")).sum::<f64>()
        })
    };
    (0..3).map(|_| at_once()).fold(0.0, f64::max)
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_avx512() -> bool {
    false
}

/// One thread's FLOP/s over `budget`, on the widest vectors.
fn one_thread(budget: Duration) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F (checked just above), the one feature the function enables.
        return unsafe { avx512::one_thread(budget) };
    }
    timed(budget, 16.0, || {
        // x ← x·a + b with a just under 1 converges to b / (1 - a) and never overflows; the
        // inputs pass through black_box so that the compiler can neither fold the chains nor
        // shorten them.
        let (a, b) = (black_box(f32x8::splat(0.999_999)), black_box(f32x8::splat(1e-6)));
        let mut acc = [f32x8::splat(0.0); CHAINS];
        for _ in 0..ROUND {
            for x in acc.iter_mut() {
                *x = x.mul_add(a, b);
            }
        }
        black_box(acc);
    })
}

/// FLOP/s of `round` (ROUND x CHAINS FMAs of `flops_per_fma` each) repeated for `budget`.
fn timed(budget: Duration, flops_per_fma: f64, mut round: impl FnMut()) -> f64 {
    let start = Instant::now();
    let mut rounds = 0u64;
    while start.elapsed() < budget || rounds == 0 {
        round();
        rounds += 1;
    }
    (rounds * (ROUND * CHAINS) as u64) as f64 * flops_per_fma / start.elapsed().as_secs_f64()
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::{__m512, _mm512_fmadd_ps, _mm512_set1_ps, _mm512_setzero_ps};
    use std::hint::black_box;
    use std::time::Duration;

    use super::{CHAINS, ROUND, timed};

    /// The 16-lane loop.
    ///
    /// # Safety
    /// The CPU must have AVX-512F.
    pub(super) unsafe fn one_thread(budget: Duration) -> f64 {
        // SAFETY: the caller has checked for AVX-512F, the one feature `round` enables.
        timed(budget, 32.0, || unsafe { round() })
    }

    #[target_feature(enable = "avx512f")]
    fn round() {
        let (a, b) = (_mm512_set1_ps(black_box(0.999_999)), _mm512_set1_ps(black_box(1e-6)));
        let mut acc: [__m512; CHAINS] = [_mm512_setzero_ps(); CHAINS];
        for _ in 0..ROUND {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        black_box(acc);
    }
}
