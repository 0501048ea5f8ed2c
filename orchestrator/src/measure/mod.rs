//! The measurement tools, kept apart from the product's commands: the benchmarks ([`bench`]), the
//! fault soak ([`soak`]) and the network namespaces that stand in for other hosts ([`netns`]).

pub mod bench;
pub mod netns;
pub mod soak;
