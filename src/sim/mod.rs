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

/// Every name [`closed_loop::RenderScenario::by_name`] accepts (what an unknown scenario's
/// error lists): [`closed_loop::SCENARIO_NAMES`], each bundled photograph's `photo-NAME`
/// after `photo`, then [`closed_loop::FILMED_AND_BUMPED_SCENARIO_NAMES`].
pub fn accepted_scenario_names() -> Vec<String> {
    let mut names: Vec<String> = closed_loop::SCENARIO_NAMES.iter().map(|n| n.to_string()).collect();
    let at = names.iter().position(|n| n == "photo").map_or(names.len(), |k| k + 1);
    names.splice(at..at, render::BUNDLED_PHOTOS.iter().map(|(p, _)| format!("photo-{p}")));
    names.extend(
        closed_loop::FILMED_AND_BUMPED_SCENARIO_NAMES
            .iter()
            .map(|n| n.to_string()),
    );
    names
}
