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
//!
//! The entry points:
//! - [`process_recording`]: a recording (folder or MCAP) through the whole pipeline, to a
//!   [`Summary`] and optional logs ([`logging`]);
//! - [`detect_markers`]: the two markers in a stereo pair (section V of the paper);
//! - [`calibrate`]: the self-calibration of eqs. (24)–(29) and (38) over robot stations;
//! - [`MixedController`]: the mixed IBVS/PBVS law of eq. (36), frame by frame;
//! - [`open_recording`]: the frames of a recording, in order;
//! - [`AppConfig`]: every stage's configuration (`--config`), with documented defaults.
//!
//! `docs/architecture.md` shows the module tree and where each equation lives.
#![deny(missing_docs)]

pub use calibration::{CalibrationConfig, CalibrationEstimate, OnlineCalibrator, calibrate};
pub use config::{AppConfig, PipelineSettings, StageConfigs};
pub use control::{ControlConfig, Controller, ControllerKind, Decision, MixedController};
pub use pipeline::{FrameSink, RunReport, process_recording, run_pipeline};
pub use recording::{Recording, RecordingMeta, open_recording};
pub use summary::Summary;
pub use vision::{MarkerDetections, VisionConfig, detect_markers};

pub mod batch;
pub mod calibration;
pub mod codec;
pub mod config;
pub mod control;
pub mod evaluate;
pub mod experiments;
#[cfg(feature = "live")]
pub mod live;
pub mod logging;
pub mod model;
pub mod pipeline;
pub mod recording;
pub mod rig;
pub mod sim;
pub mod stats;
pub mod summary;
pub mod vision;
