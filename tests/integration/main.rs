//! quadtrack's integration tests across crates: one binary, one module per area, behaviour over
//! internals. The simulator's own tests live in its crate (`shared/sim/src/tests`).

mod bad_input;
mod critic;
mod dashboard;
mod depth_noise;
mod distill;
mod episodes;
mod fine_tune;
mod hosts;
mod kernels;
mod learning;
mod link;
mod randomize;
mod recipe;
mod runtime;
mod secured;
mod tensorboard;

/// Asserts that `toml` is refused as a `C` with a one-line error that contains `needle` (the
/// field it names, or serde's word for the mistake).
fn assert_refused<C: sim::TomlConfig + std::fmt::Debug>(toml: &str, needle: &str) {
    let err = C::from_toml_str(toml).expect_err(toml).to_string();
    assert!(err.contains(needle) && !err.contains('\n'), "{toml}: {err}");
}

/// A reflected CRC-32 with `polynomial` (reversed form), bit by bit: slow, and independent of
/// the crates the code under test uses (IEEE: 0xedb8_8320; Castagnoli: 0x82f6_3b78).
fn bitwise_crc(polynomial: u32, bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ polynomial } else { crc >> 1 };
        }
    }
    !crc
}
