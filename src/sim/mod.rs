//! Simulators: a deterministic random source, the closed-loop point simulator, and the
//! stereo renderer.

pub mod closed_loop;
pub mod point;
pub mod render;
pub mod rng;
pub mod silhouette;
