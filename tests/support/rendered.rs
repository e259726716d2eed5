//! What the rendered closed-loop tests share (`tests/readme_claims.rs`,
//! `tests/rendered_loop.rs`, `tests/rig_change.rs`, `tests/reading_lag.rs`,
//! `tests/interlaced.rs`).
#![allow(dead_code)] // each test binary uses its own part

use stereoservo::config::AppConfig;
use stereoservo::control::ControllerKind;
use stereoservo::recording::Truth;
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario, RenderedRun, RenderedRunOptions, run_rendered};

/// One rendered run of scenario `name` with the mixed controller and the scenario's goal,
/// recorded where `record` says.
pub fn run_mixed(name: &str, seed: u64, record: Option<RecordTo>) -> RenderedRun {
    run_scenario(&RenderScenario::by_name(name).expect("scenario"), seed, record)
}

/// [`run_mixed`] of a scenario as given (one changed from its name's).
pub fn run_scenario(scn: &RenderScenario, seed: u64, record: Option<RecordTo>) -> RenderedRun {
    let opts = RenderedRunOptions {
        seed,
        record,
        ..RenderedRunOptions::default()
    };
    run_rendered(
        scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &opts,
        Vec::new(),
    )
    .expect("rendered run")
}

/// The bump of a bumped-rig run: the first frame whose true target (rig frame) differs
/// from the first frame's.
pub fn bump_frame(truth: &Truth) -> u64 {
    let target_of = |f: &stereoservo::recording::TruthFrame| f.target_rig_mm.expect("per-frame target");
    let first = target_of(&truth.frames[0]);
    truth
        .frames
        .iter()
        .find(|f| target_of(f) != first)
        .expect("the rig moved")
        .frame
}
