//! Simulators: a deterministic random source, the closed-loop point simulator, and the
//! stereo renderer.

pub mod closed_loop;
pub mod point;
pub mod render;
#[cfg(feature = "bench-internals")]
pub mod rng;
#[cfg(not(feature = "bench-internals"))]
pub(crate) mod rng;
pub mod silhouette;
