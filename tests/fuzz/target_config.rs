//! Target `config`: the TOML configuration (`--config`).
//!
//! Bases: the full default configuration as serialised (with and without a `[render]`
//! table) and the bundled `fixtures/*.toml`. Mutations: values to NaN, ±inf, 1e308,
//! 5e-324, −1, 0, i64 limits, out-of-range integers, values near their domain's edges
//! (scaled by 0.5…1000, ±1), wrong types (strings, booleans, dates, tables, arrays of
//! the wrong length); keys duplicated, renamed, removed, unknown; tables duplicated,
//! unknown, turned into arrays of tables; lines swapped or moved to another table;
//! deeply nested arrays; bytes flipped, the text cut anywhere (invalid UTF-8 included).
//!
//! Checks: `AppConfig::from_toml` is `Ok` or a one-line `Err`, and `AppConfig::read` of
//! the same bytes agrees. When it validates: a renderer from its `[render]` table is
//! made or refused cleanly; the control stage (the closed-loop point simulator with the
//! configured controller and calibration) never issues a command longer than the clamp
//! nor a non-finite one; sometimes the whole pipeline runs with it on a small recording
//! (same clamp check), and sometimes the command line (`process --config`: exit 0, or 2
//! with one line).

use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

use stereoservo::ControllerKind;
use stereoservo::config::AppConfig;
use stereoservo::rig::StereoRig;
use stereoservo::sim::point::{Scenario, SimConfig, simulate};
use stereoservo::sim::render::{RenderConfig, StereoRenderer};

use crate::Depth;
use crate::common::{Input, check_command, fixture, note, one_line, reach, run_cli, run_pipeline_on, work_dir};
use crate::mutate::{NUMBER_TEXTS, Rng, havoc};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// The edge values of the other cases may leave their key's domain (a gain × 10, a side
/// of 8193), so no rate fixes how many validate; the control share does: 1 in 8 cases
/// is a base unchanged (the serialised defaults, `fixtures/fixture.toml`,
/// `fixtures/pre-grasp.toml`), which parses and validates, and whose closed loop of the
/// point simulator (30 steps of the paper scenario from its start, a few hundred mm from
/// r*) issues commands: p ≥ 1/8 for both.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "parsed and validated",
        p_min: 1.0 / 8.0,
    },
    Depth {
        name: "simulated a command",
        p_min: 1.0 / 8.0,
    },
];

fn bases() -> &'static [String] {
    static B: OnceLock<Vec<String>> = OnceLock::new();
    B.get_or_init(|| {
        let full = AppConfig {
            render: Some(RenderConfig::default()),
            ..AppConfig::default()
        };
        let mut v = vec![
            toml::to_string(&full).expect("the default config serialises"),
            toml::to_string(&AppConfig::default()).expect("the default config serialises"),
        ];
        for f in ["fixture.toml", "pre-grasp.toml"] {
            v.push(std::fs::read_to_string(fixture(f)).expect("bundled config"));
        }
        v
    })
}

const TOML_VALUES: &[&str] = &[
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "0",
    "-0.0",
    "0.0",
    "1",
    "2",
    "2.0",
    "1.9999999999",
    "0.000001",
    "1e308",
    "-1e308",
    "1e-308",
    "5e-324",
    "1e309",
    "-1",
    "-1.0",
    "3",
    "64",
    "65",
    "1024",
    "1025",
    "10000",
    "10001",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "9223372036854775808",
    "0x7fffffff",
    "0o777",
    "0b1",
    "1_000",
    "\"text\"",
    "''",
    "true",
    "false",
    "[]",
    "[1, 2]",
    "[nan, nan, nan]",
    "[inf, 0.5, 0.5]",
    "[1e308, -1e308, 0.0]",
    "[0.5, 0.5]",
    "[0.5, 0.5, 0.5, 0.5]",
    "[2000.0, 100.0]",
    "[100.0, 100.0]",
    "[-5.0, 5.0]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "[[1]]",
    "\"\"\"multi\nline\"\"\"",
    "[\"a\", 1]",
];

fn numeric_variant(rng: &mut Rng, v: &str) -> Option<String> {
    let x: f64 = v.trim().parse().ok()?;
    let is_int = !v.contains(['.', 'e', 'E', 'n', 'i']);
    let y = match rng.below(6) {
        0 => x * rng.pick(&[0.0, 0.5, 0.99, 1.01, 2.0, 10.0, 1000.0, 1e6, -1.0]),
        1 => x + 1.0,
        2 => x - 1.0,
        3 => x * (1.0 + 1e-12),
        4 => f64::from_bits(x.to_bits().wrapping_add(1)),
        _ => x * rng.unit() * 2.0,
    };
    Some(if is_int && y.is_finite() && y.abs() < 9e18 {
        format!("{}", y.round() as i64)
    } else if y.is_nan() {
        "nan".into()
    } else if y.is_infinite() {
        if y > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{y:?}")
    })
}

fn new_value(rng: &mut Rng, old: &str) -> String {
    let old = old.trim();
    if let Some(inner) = old.strip_prefix('[').and_then(|s| s.strip_suffix(']'))
        && !inner.contains('[')
        && rng.one_in(2)
    {
        let mut items: Vec<String> = inner.split(',').map(|s| s.trim().to_string()).collect();
        match rng.below(4) {
            0 if !items.is_empty() => {
                items.remove(rng.below(items.len()));
            }
            1 => items.push(rng.pick(TOML_VALUES).to_string()),
            _ if !items.is_empty() => {
                let i = rng.below(items.len());
                items[i] = numeric_variant(rng, &items[i]).unwrap_or_else(|| rng.pick(TOML_VALUES).to_string());
            }
            _ => {}
        }
        return format!("[{}]", items.join(", "));
    }
    match rng.below(4) {
        0 | 1 => numeric_variant(rng, old).unwrap_or_else(|| rng.pick(TOML_VALUES).to_string()),
        2 => rng.pick(TOML_VALUES).to_string(),
        _ => format!("\"{}\"", rng.pick(NUMBER_TEXTS)),
    }
}

/// A value inside (or at the edge of) its key's domain: the configuration still
/// validates, so the stages run with it.
fn edge_value(rng: &mut Rng, key: &str, old: &str) -> String {
    let specials: &[&str] = match key {
        "max_step_mm" => &["1e-300", "5e-324", "1e-9", "0.001", "1e300", "1.7976931348623157e308"],
        "kp1" | "kp2" => &[
            "[1e-9, 1e-9, 1e-9]",
            "[1.999999, 1.999999, 1.999999]",
            "[1.0, 0.001, 1.9]",
        ],
        "k_prime_p2" => &["[0.0, 0.0, 0.0]", "[1e300, 1e300, 1e300]", "[100.0, 0.0, 1.0]"],
        "r_star_rig_mm" => &["[0.0, 0.0, 0.0]", "[1e300, -1e300, 0.0]", "[0.0, 110.0, 0.0]"],
        "frames_per_step" => &["1", "2", "10000"],
        "window_stations" => &["3", "4", "10000"],
        "refine_iterations" => &["1", "2", "10000"],
        "ibvs_excitation_mm" | "station_tolerance_mm" | "min_depth_span_mm" | "min_noise_px" => {
            &["0.0", "1e-300", "1e300"]
        }
        "arrival_tolerance_mm" | "arrival_tolerance_px" | "max_residual_px" | "max_condition" => {
            &["1e-300", "1e300", "5e-324"]
        }
        "min_area_px" => &["1", "2", "40000"],
        "max_area_px" => &["50", "4294967295"],
        "min_roundness" | "ambiguity_ratio" | "min_saturation" => &["0.0", "1.0", "0.999"],
        "hue_min_deg" | "hue_max_deg" => &["0.0", "359.9", "180.0"],
        "decode_workers" | "segment_workers" => &["1", "64"],
        "channel_capacity" => &["1", "1024"],
        "border_margin_px" => &["0", "1000", "4294967295"],
        "width" | "height" => &["1", "2", "8192", "8193", "65535"],
        "count" => &["1", "10000", "10001", "9223372036854775807"],
        "candidate_positions" => &["0", "1000", "1001", "9223372036854775807"],
        "supersample" => &["1", "16"],
        "noise_sigma" => &["0.0", "1e300"],
        "radius_mm" => &["1e-300", "1e300"],
        _ => &[],
    };
    if !specials.is_empty() && rng.one_in(2) {
        return rng.pick(specials).to_string();
    }
    match old.trim().parse::<f64>() {
        Ok(x) => {
            let y = x * rng.pick(&[0.1, 0.5, 0.9, 1.1, 1.5, 2.0, 10.0]);
            if old.contains(['.', 'e']) {
                format!("{y:?}")
            } else {
                format!("{}", y.round() as i64)
            }
        }
        Err(_) => old.trim().to_string(),
    }
}

fn mutate_within_domain(rng: &mut Rng, lines: &mut [String]) {
    let kvs: Vec<usize> = (0..lines.len()).filter(|&i| is_kv(&lines[i])).collect();
    if kvs.is_empty() {
        return;
    }
    let i = *rng.pick(&kvs);
    let (k, v) = lines[i].split_once('=').expect("a key = value line");
    let (k, v) = (k.trim().to_string(), v.to_string());
    lines[i] = format!("{k} = {}", edge_value(rng, &k, &v));
}

fn is_kv(line: &str) -> bool {
    let t = line.trim_start();
    !t.starts_with('[') && !t.starts_with('#') && t.contains('=')
}

fn mutate_lines(rng: &mut Rng, lines: &mut Vec<String>) {
    let kvs: Vec<usize> = (0..lines.len()).filter(|&i| is_kv(&lines[i])).collect();
    let headers: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].trim_start().starts_with('['))
        .collect();
    let n = lines.len();
    match rng.below(12) {
        0..=4 if !kvs.is_empty() => {
            let i = *rng.pick(&kvs);
            let (k, v) = lines[i].split_once('=').expect("a key = value line");
            let (k, v) = (k.to_string(), v.to_string());
            lines[i] = format!("{k}= {}", new_value(rng, &v));
        }
        5 if n > 0 => {
            lines.remove(rng.below(n));
        }
        6 if n > 0 => {
            let l = lines[rng.below(n)].clone();
            lines.insert(rng.below(n + 1), l);
        }
        7 if n > 1 => {
            let (a, b) = (rng.below(n), rng.below(n));
            lines.swap(a, b);
        }
        8 if !kvs.is_empty() => {
            let i = *rng.pick(&kvs);
            let (k, v) = lines[i].split_once('=').expect("a key = value line");
            let k = match rng.below(3) {
                0 => format!("{}_x ", k.trim()),
                1 => k.trim().chars().skip(1).collect::<String>() + " ",
                _ => k.trim().to_uppercase() + " ",
            };
            lines[i] = format!("{k}={v}");
        }
        9 if !headers.is_empty() => {
            let i = *rng.pick(&headers);
            let h = lines[i].trim().trim_matches(['[', ']']).to_string();
            lines[i] = match rng.below(3) {
                0 => format!("[[{h}]]"),
                1 => format!("[{h}.extra]"),
                _ => format!("[{h}x]"),
            };
        }
        10 => {
            let extra = match rng.below(5) {
                0 => "bogus = 1".to_string(),
                1 => "[unknown]".to_string(),
                2 => format!("control.max_step_mm = {}", rng.pick(TOML_VALUES)),
                3 => format!(
                    "a = {}{}",
                    "[".repeat(rng.range(100, 100_000)),
                    "]".repeat(rng.range(0, 100))
                ),
                _ => format!("s = \"{}\"", "x".repeat(rng.range(1000, 1 << 20))),
            };
            lines.insert(rng.below(n + 1), extra);
        }
        _ => {
            // Move a key to another table.
            if let (Some(&i), Some(&h)) = (
                kvs.get(rng.below(kvs.len().max(1))),
                headers.get(rng.below(headers.len().max(1))),
            ) {
                let l = lines.remove(i);
                let at = if h < i { h + 1 } else { h };
                lines.insert(at.min(lines.len()), l);
            }
        }
    }
}

pub fn generate(rng: &mut Rng) -> Input {
    let base = rng.pick(bases()).clone();
    let mut lines: Vec<String> = base.lines().map(str::to_string).collect();
    if rng.one_in(8) {
        // The control share: a base as it is (LF or CRLF line ends), which must validate
        // and run (see DEPTHS).
        return Input::Bytes(lines.join(if rng.one_in(2) { "\r\n" } else { "\n" }).into_bytes());
    }
    if rng.one_in(2) {
        for _ in 0..rng.range(1, 5) {
            mutate_within_domain(rng, &mut lines);
        }
    } else {
        for _ in 0..rng.range(1, 3) {
            mutate_lines(rng, &mut lines);
        }
    }
    let mut bytes = lines.join(if rng.one_in(8) { "\r\n" } else { "\n" }).into_bytes();
    if rng.one_in(8) {
        havoc(rng, &mut bytes, 3);
    }
    if rng.one_in(16) {
        bytes.truncate(rng.below(bytes.len() + 1));
    }
    Input::Bytes(bytes)
}

/// Runs the point simulator's closed loop with the configuration: the commands stay
/// within the clamp.
fn control_within_clamp(cfg: &AppConfig, digest: u64) -> Result<(), String> {
    let per_step = cfg.control.frames_per_step.max(1);
    let sim = SimConfig {
        noise_px: [0.0, 0.3, 1.0, 3.0][(digest % 4) as usize],
        actuation_noise_mm: [0.0, 0.5][((digest >> 2) % 2) as usize],
        max_steps: (1500 / per_step).clamp(1, 30),
        seed: digest,
        control: cfg.control.clone(),
        calibration: cfg.calibration.clone(),
        biased_station: None,
    };
    let scn = if digest & 16 == 0 {
        Scenario::paper()
    } else {
        Scenario::paper_parallel()
    };
    let run = simulate(&scn, ControllerKind::Mixed, &sim);
    let max = cfg.control.max_step_mm;
    note("simulated frames", run.frames.len() as u64);
    note("simulated commands", run.steps as u64);
    if run.steps > 0 {
        reach(2);
    }
    for f in &run.frames {
        for c in [f.decision.command_robot_mm, f.decision.command_rig_mm]
            .into_iter()
            .flatten()
        {
            check_command(&[c.x, c.y, c.z], max).map_err(|e| format!("simulated frame {}: {e}", f.frame))?;
        }
    }
    Ok(())
}

/// Makes a renderer from the `[render]` table (a clean refusal, or a renderer whose
/// frames have the configured size). Building takes time in proportion to width ×
/// height (legitimately: up to 8192 × 8192), so a valid table over 2^20 pixels is not
/// built here.
fn render_check(render: &RenderConfig) -> Result<(), String> {
    let pixels = u64::from(render.width) * u64::from(render.height);
    let valid = render.width <= 8192
        && render.height <= 8192
        && render.clutter.count <= 10_000
        && render.clutter.candidate_positions <= 1_000;
    if valid && pixels > 1 << 20 {
        note("renderer too big to build here", 1);
        return Ok(());
    }
    match StereoRenderer::new(&StereoRig::paper_nominal(), render.clone(), 1) {
        Err(e) => {
            note("renderer refused", 1);
            one_line("renderer refused", &e.to_string())
        }
        Ok(mut r) => {
            note("renderer made", 1);
            // Rendering grows with the pixels and the supersampling: only small ones here.
            let work = u64::from(render.width) * u64::from(render.height) * u64::from(render.supersample).pow(2);
            if work <= 200_000 {
                let pair = r.render_pair(
                    nalgebra::Vector3::new(0.0, 0.0, 1500.0),
                    nalgebra::Vector3::new(-100.0, 50.0, 1000.0),
                    0,
                );
                if pair.left.dimensions() != (render.width, render.height) {
                    return Err(format!("rendered {:?}", pair.left.dimensions()));
                }
            }
            Ok(())
        }
    }
}

pub fn execute(input: &Input) -> Result<(), String> {
    let bytes = input.bytes();
    let digest = input.digest();
    let text = String::from_utf8_lossy(bytes);
    let parsed = AppConfig::from_toml(&text, Path::new("fuzz.toml"));
    let file = work_dir().join("fuzz.toml");
    if digest.is_multiple_of(4) || digest % 32 == 1 {
        std::fs::write(&file, bytes).map_err(|e| e.to_string())?;
    }
    if digest.is_multiple_of(4) {
        let read = AppConfig::read(&file);
        if let Err(e) = &read {
            one_line("AppConfig::read error", &e.to_string())?;
        }
        if std::str::from_utf8(bytes).is_ok() && read.is_ok() != parsed.is_ok() {
            return Err(format!("read {:?} but from_toml {:?}", read.is_ok(), parsed.is_ok()));
        }
    }
    if digest % 32 == 1 {
        let rec = crate::target_mcap::small_recording();
        let args = [
            "process".as_ref(),
            rec.as_os_str(),
            "--config".as_ref(),
            file.as_os_str(),
        ];
        run_cli(args, Duration::from_secs(8))?;
    }
    let cfg = match parsed {
        Err(e) => {
            note("config refused", 1);
            return one_line("from_toml error", &e.to_string());
        }
        Ok(c) => c,
    };
    note("config accepted", 1);
    reach(1);
    cfg.validate()
        .map_err(|e| format!("from_toml gave a config that does not validate: {e}"))?;
    if let Some(r) = &cfg.render {
        render_check(r)?;
    }
    control_within_clamp(&cfg, digest)?;
    if digest % 8 == 3 {
        run_pipeline_on(crate::target_mcap::small_recording(), cfg.stages())?;
    }
    Ok(())
}
