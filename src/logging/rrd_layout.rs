//! What the Rerun viewer shows when it opens a log of the [`super::RrdSink`]: the default
//! layout (a blueprint written into the `.rrd`), and the colours and legend of the marks.
//!
//! Layout: the two camera images side by side across the top, large; below them the 3-D
//! rig, the time series looked at first (calibration valid and the mode, the r_pq error
//! against the truth when there is truth, Zp), and a tab of the frame's numbers (the
//! marks' positions, areas, roundness and confidence, the estimate, the legend), the
//! summary, the warnings and p1 … p7. The time panel follows the `frame` timeline to its
//! end; the blueprint and selection panels start collapsed.

use super::rerun_api as rerun;
use rerun::blueprint::components::{PanelState, PlayState};
use rerun::blueprint::{
    Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView, Tabs,
    TextDocumentView, TextLogView, TimePanel, TimeSeriesView, Vertical,
};

use super::rrd_sink::FRAME_TIMELINE;

/// Opacity of the marks' class colours in the segmentation masks: enough to see which
/// pixels a marker's colour class took, little enough to see the image through them.
pub(crate) const MASK_ALPHA: u8 = 100;

/// Colours of the 3-D points (RGB) and their legend: P is yellow, Q red; the truth is the
/// full colour and the largest, the marks triangulated from the centroids ("measured")
/// the pale tone, the estimate blue (light for P, deep for Q); the command is the magenta
/// arrow.
pub(crate) const TRUTH_P_RGB: [u8; 3] = [255, 220, 0];
pub(crate) const TRUTH_Q_RGB: [u8; 3] = [255, 40, 40];
pub(crate) const MEASURED_P_RGB: [u8; 3] = [200, 200, 120];
pub(crate) const MEASURED_Q_RGB: [u8; 3] = [200, 120, 120];
pub(crate) const ESTIMATE_P_RGB: [u8; 3] = [170, 190, 255];
pub(crate) const ESTIMATE_Q_RGB: [u8; 3] = [60, 110, 255];
pub(crate) const COMMAND_RGB: [u8; 3] = [230, 60, 230];

/// The legend of the 3-D view (markdown, the static `/legend` document).
pub(crate) const LEGEND_3D: &str = "**3-D:** P yellow, Q red. **Truth**: full colour, large \
    (labelled when known). **Measured** (from the centroids): pale, small (labelled when there is \
    no truth). **Estimate**: light blue P, deep blue Q. **Command**: magenta arrow. \
    **Frusta**: green calibrated, grey nominal. **Images**: marks' pixels tinted, box, centroid.";

/// The default layout of a log; `with_truth` adds the r_pq error series (it exists only
/// when the true target is known).
pub(crate) fn default_blueprint(with_truth: bool) -> Blueprint {
    let camera = |side: &str| {
        ContainerLike::from(Spatial2DView::new(format!("{side} camera")).with_origin(format!("/rig/{side}/image")))
    };
    let images = Horizontal::new([camera("left"), camera("right")]);
    let rig = Spatial3DView::new("rig (mm)").with_origin("/rig");
    let mut series: Vec<ContainerLike> = vec![
        TimeSeriesView::new("valid (0/1), mode (1 IBVS, 2 PBVS)")
            .with_origin("/")
            .with_contents(["/calibration/valid", "/control/mode"])
            .into(),
    ];
    if with_truth {
        series.push(
            TimeSeriesView::new("r_pq error against truth (mm)")
                .with_origin("/rig/r_pq_error_mm")
                .into(),
        );
    }
    series.push(
        TimeSeriesView::new("Zp = p7/p6 (mm)")
            .with_origin("/calibration/zp_mm")
            .into(),
    );
    let tabs = Tabs::new([
        TextDocumentView::new("frame").with_origin("/frame").into(),
        TextDocumentView::new("summary").with_origin("/summary").into(),
        TextLogView::new("warnings").with_origin("/log").into(),
        TimeSeriesView::new("calibration p1 … p7, residual, σ(Zp)/Zp")
            .with_origin("/calibration")
            .with_contents(["$origin/**", "- /calibration/valid", "- /calibration/zp_mm"])
            .into(),
    ]);
    let texts = Vertical::new([
        tabs.into(),
        TextDocumentView::new("legend").with_origin("/legend").into(),
    ])
    .with_row_shares([3.0, 1.0]);
    let lower =
        Horizontal::new([rig.into(), Vertical::new(series).into(), texts.into()]).with_column_shares([2.0, 1.5, 1.5]);
    Blueprint::new(Vertical::new([images.into(), lower.into()]).with_row_shares([3.0, 2.0]))
        .with_auto_views(false)
        .with_auto_layout(false)
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_timeline(FRAME_TIMELINE)
                .with_play_state(PlayState::Following)
                .with_state(PanelState::Collapsed),
        )
}
