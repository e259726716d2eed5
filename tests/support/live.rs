//! What the live end-to-end tests share (`tests/live.rs`, `tests/golden.rs`): child
//! processes killed when dropped, free loopback ports, and a peer that publishes a
//! recording into `run` frame by frame.
#![allow(dead_code)] // each test binary uses its own part

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_stereoservo");
/// The paper scenario's hand-eye rotation (eq. 39), as the plant's scenes have it.
pub const RIG_FROM_ROBOT: &str = "0,-1,0,0,0,-1,1,0,0";
/// No test process may outlive this (a hang guard only).
pub const HANG_GUARD: Duration = Duration::from_secs(120);

/// A child process killed when dropped (also when a test fails).
pub struct Guard {
    child: Option<Child>,
    name: &'static str,
}

impl Guard {
    pub fn spawn(name: &'static str, args: &[String]) -> Guard {
        let child = Command::new(BIN)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Guard {
            child: Some(child),
            name,
        }
    }

    /// Waits at most `bound` for the exit; the exit status and the output.
    pub fn wait(&mut self, bound: Duration) -> (ExitStatus, String) {
        let start = Instant::now();
        let child = self.child.as_mut().expect("running");
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                let out = self.child.take().expect("child").wait_with_output().expect("output");
                let text = format!(
                    "{} stdout:\n{}\n{} stderr:\n{}",
                    self.name,
                    String::from_utf8_lossy(&out.stdout),
                    self.name,
                    String::from_utf8_lossy(&out.stderr)
                );
                return (status, text);
            }
            assert!(start.elapsed() < bound, "{} did not end within {bound:?}", self.name);
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The running child's process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A free TCP port on 127.0.0.1 (bound, read, released).
pub fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    l.local_addr().expect("addr").port()
}

/// What a lockstep peer saw.
pub struct Lockstep {
    /// The frames published (up to the one the controller arrived at).
    pub published: usize,
    /// The increment published for each frame, by frame number (m on the wire).
    pub increments: BTreeMap<u64, nalgebra::Vector3<f64>>,
    /// Whether `run` said it arrived (on the last frame published).
    pub arrived: bool,
}

/// Publishes `recording` (PNG frames) into a `run` listening on `port`, frame by frame:
/// pose, left, right, each stamped at the frame, then waits for that frame's increment,
/// target and status (in that order, each bounded) before the next frame. Stops at the
/// frame whose status says the controller arrived.
pub fn publish_lockstep(port: u16, recording: &Path) -> Lockstep {
    use stereoservo::live::messages as m;
    use stereoservo::recording::{EncodedImage, RecordingEvent};
    use zenoh::Wait;

    let session = stereoservo::live::ZenohOptions {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    }
    .open()
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<(&'static str, Vec<u8>)>();
    let mut subs = Vec::new();
    for key in [m::INCREMENT_KEY, m::TARGET_KEY, m::STATUS_KEY] {
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(key)
            .callback(move |sample| {
                let _ = tx.send((key, sample.payload().to_bytes().to_vec()));
            })
            .wait()
            .unwrap();
        subs.push(sub);
    }
    let publisher = |key: &'static str| session.declare_publisher(key).wait().unwrap();
    let (pose_pub, left_pub, right_pub) = (publisher(m::ROBOT_KEY), publisher(m::LEFT_KEY), publisher(m::RIGHT_KEY));
    let start = Instant::now();
    for p in [&pose_pub, &left_pub, &right_pub] {
        while !p.matching_status().wait().unwrap().matching() {
            assert!(start.elapsed() < Duration::from_secs(30), "run never subscribed");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let base_ns = m::wall_clock_ns();
    let bytes = |img: EncodedImage| match img {
        EncodedImage::Compressed { bytes, .. } => bytes,
        EncodedImage::Rgb8 { .. } => panic!("{} holds raw images, not PNG files", recording.display()),
    };
    let mut out = Lockstep {
        published: 0,
        increments: BTreeMap::new(),
        arrived: false,
    };
    for ev in stereoservo::open_recording(recording).unwrap() {
        let RecordingEvent::Frame(raw) = ev else { continue };
        let stamp_ns = base_ns + (raw.t_s * 1e9).round() as i64;
        let reading = m::RobotReading {
            stamp_ns,
            position_robot_mm: raw.robot_mm.unwrap(),
        };
        pose_pub
            .put(m::encode_robot(m::RobotMsgType::Pose, &reading).unwrap())
            .wait()
            .unwrap();
        let left = m::encode_compressed_image(stamp_ns, "left", "png", &bytes(raw.left.unwrap())).unwrap();
        let right = m::encode_compressed_image(stamp_ns, "right", "png", &bytes(raw.right.unwrap())).unwrap();
        left_pub.put(left).wait().unwrap();
        right_pub.put(right).wait().unwrap();
        out.published += 1;
        // This frame's three messages, in order (a watchdog hold may come between frames).
        let mut seen = Vec::new();
        loop {
            let (key, data) = rx
                .recv_timeout(Duration::from_secs(20))
                .expect("a decision for the frame");
            let stamp = match key {
                m::INCREMENT_KEY => m::decode_increment(&data).unwrap().0,
                m::TARGET_KEY => m::decode_target(&data).unwrap().0,
                _ => m::decode_status(&data).unwrap().stamp_ns,
            };
            if stamp != stamp_ns {
                continue;
            }
            if key == m::INCREMENT_KEY {
                out.increments.insert(raw.frame, m::decode_increment(&data).unwrap().1);
            }
            seen.push(key);
            if key == m::STATUS_KEY {
                let status = m::decode_status(&data).unwrap();
                assert_eq!(status.frame, Some(raw.frame));
                out.arrived = status.arrived;
                break;
            }
        }
        assert_eq!(
            seen,
            [m::INCREMENT_KEY, m::TARGET_KEY, m::STATUS_KEY],
            "frame {}",
            raw.frame
        );
        if out.arrived {
            break; // run ends here
        }
    }
    out
}
