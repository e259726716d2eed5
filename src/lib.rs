//! # stereoservo
//!
//! Online self-calibration of a stereo rig from a robot's approach motion, and mixed
//! image-based / position-based visual control of that approach: the system of Shen,
//! Xu, Tan and Yu, "Mixed Visual Control Method for Robots With Self-Calibrated Stereo
//! Rig", IEEE Trans. Instrum. Meas. 59(2), 2010.
//!
//! Modules follow the data flow: [`recording`] → [`vision`] → [`calibration`] →
//! [`control`] → [`pipeline`] → [`logging`], with the geometry in [`rig`] and
//! [`model`], and the simulators in [`sim`].
#![deny(missing_docs)]

pub mod calibration;
pub mod config;
pub mod control;
pub mod evaluate;
pub mod experiments;
pub mod logging;
pub mod model;
pub mod pipeline;
pub mod recording;
pub mod rig;
pub mod sim;
pub mod stats;
pub mod summary;
pub mod vision;
