//! The live pipeline over Zenoh (feature `live`): `stereoservo run` closes the loop with a
//! robot — stereo frames and the robot's pose in, commands out — and `stereoservo plant`
//! is the rendered simulator as that robot. `docs/live.md` describes the contract.
//!
//! - [`transport`]: the Zenoh session from the flags (peer, multicast scouting off,
//!   explicit endpoints, an optional JSON5 file);
//! - [`messages`]: key expressions and their ROS 2 messages, in the project's CDR;
//! - [`source`]: subscribers → [`source::Inbox`] (pairing by stamp, drop-oldest) →
//!   [`source::LiveSource`], a closed-loop [`crate::pipeline::Source`];
//! - [`publisher`]: increment, target and status per decision; holds; the watchdog;
//! - [`safety`]: fresh readings, the step clamp and the workspace box;
//! - [`run`]: `run` wired up; [`plant`]: `plant`, and [`bump`] its script of a bumped
//!   scenario (the retreat and the rig's move between two approaches).

pub mod bump;
pub mod messages;
pub mod plant;
pub mod publisher;
pub mod run;
pub mod safety;
pub mod source;
pub mod transport;

pub use plant::{PlantOptions, PlantReport, run_plant};
pub use run::{LiveError, LiveKeys, LiveRun, LiveRunOptions, run_live};
pub use transport::ZenohOptions;
