//! Throughput of `batch`: the same manifest with one recording at a time and with two at
//! a time, in one process, alternately, and the ratio.
//!
//! The manifest: the three fixtures (paper, distortion, bad-input: 280 frames), listed
//! STEREOSERVO_BENCH_COPIES times (default 3) under different names. Four settings:
//! jobs 1 and 2, each with the batch default of one decode and one segmentation thread
//! per recording (`--workers-per-recording 1`) and with the pipeline's own default (2 + 2,
//! `--workers-per-recording 0`). Each setting runs STEREOSERVO_BENCH_ROUNDS times (default
//! 3), the settings interleaved round by round so that a change in the machine's load
//! hits them alike; the best round of each is reported, with the load average before and
//! after.
//!
//! cargo bench --bench batch
//! cargo test --bench batch      (the same in the test profile: slower, same ratios only
//!                                if the machine is idle)

use std::path::{Path, PathBuf};
use std::time::Instant;

use stereoservo::batch::{BatchOptions, Manifest, Shard, run_batch};
use stereoservo::config::{AppConfig, PipelineSettings};

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn manifest(dir: &Path, copies: usize) -> Manifest {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let mut text = String::from("name,recording,config\n");
    for k in 0..copies {
        for f in ["paper", "distortion", "bad-input"] {
            text += &format!("c{k}-{f},{},\n", fixtures.join(f).display());
        }
    }
    let path = dir.join("bench.csv");
    std::fs::write(&path, &text).expect("manifest");
    Manifest::read(&path).expect("manifest")
}

/// One run of the whole manifest into a fresh directory; its wall time, s.
fn run(manifest: &Manifest, out: PathBuf, jobs: usize, workers: Option<usize>) -> f64 {
    let opts = BatchOptions {
        out,
        shard: Shard::ALL,
        jobs,
        force: true,
        config: AppConfig::default(),
        pipeline: workers.map(|w| PipelineSettings {
            decode_workers: w,
            segment_workers: w,
            ..PipelineSettings::default()
        }),
        on_done: None,
    };
    let start = Instant::now();
    let outcome = run_batch(manifest, &opts).expect("batch");
    assert_eq!(outcome.failed(), 0, "{:?}", outcome.outcomes);
    start.elapsed().as_secs_f64()
}

fn main() {
    let copies = env_usize("STEREOSERVO_BENCH_COPIES", 3);
    let rounds = env_usize("STEREOSERVO_BENCH_ROUNDS", 3).max(1);
    let dir = tempfile::tempdir().expect("tempdir");
    let manifest = manifest(dir.path(), copies);
    let settings: [(&str, usize, Option<usize>); 4] = [
        ("jobs 1, workers 1+1", 1, Some(1)),
        ("jobs 2, workers 1+1", 2, Some(1)),
        ("jobs 1, workers 2+2", 1, None),
        ("jobs 2, workers 2+2", 2, None),
    ];
    println!(
        "batch: {} recordings ({} copies of 3 fixtures), {rounds} rounds, {} cores",
        manifest.entries.len(),
        copies,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("load average before: {}", load_average());
    let mut best = [f64::INFINITY; 4];
    for round in 0..rounds {
        for (k, (name, jobs, workers)) in settings.iter().enumerate() {
            let t = run(&manifest, dir.path().join(format!("out-{round}-{k}")), *jobs, *workers);
            println!("round {round}: {name}: {t:.2} s");
            best[k] = best[k].min(t);
        }
    }
    println!("load average after: {}", load_average());
    for (k, (name, ..)) in settings.iter().enumerate() {
        println!("best {name}: {:.2} s", best[k]);
    }
    println!(
        "ratio jobs 2 / jobs 1 (workers 1+1, the batch default): {:.2}x",
        best[0] / best[1]
    );
    println!("ratio jobs 2 / jobs 1 (workers 2+2): {:.2}x", best[2] / best[3]);
    println!(
        "ratio batch default (jobs 2, workers 1+1) / one `process` at a time (jobs 1, workers 2+2): {:.2}x",
        best[2] / best[1]
    );
}
