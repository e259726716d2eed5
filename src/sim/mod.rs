//! Simulators: a deterministic random source, the closed-loop point simulator, and the
//! stereo renderer.

pub mod render;
pub mod rng;
pub mod silhouette;
