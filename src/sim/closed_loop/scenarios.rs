//! The rendered scenarios by name ([`RenderScenario::by_name`]): the paper's scene and its
//! variants (another rig, lens distortion, clutter over 4:2:0 JPEG, photographs, a bumped
//! rig, rough or unknown hand-eye rotations, PAL frames, same-hue objects besides the mark).

#[allow(clippy::wildcard_imports)]
use super::*;

impl RenderScenario {
    /// The scenario with its frames' look replaced by `render` when given (a
    /// configuration's `[render]` table).
    pub fn with_render(mut self, render: Option<RenderConfig>) -> Self {
        if let Some(r) = render {
            self.render = r;
        }
        self
    }

    /// Sets the scenario's goal in `control`: r*, the arrival tolerance and the IBVS
    /// excitation (what `fixtures/pre-grasp.toml` sets for a replay or a live run).
    pub fn set_goal(&self, control: &mut crate::control::ControlConfig) {
        control.r_star_rig_mm = self.r_star_rig_mm;
        control.ibvs_excitation_mm = self.ibvs_excitation_mm;
        control.arrival_tolerance_mm = self.arrival_tolerance_mm;
    }

    /// A scenario by name: `paper`, `second-rig`, `distortion`, `cluttered-jpeg`,
    /// `photo` (the paper's geometry over the bundled photograph `astronaut`; `photo-NAME`
    /// for another of [`crate::sim::render::BUNDLED_PHOTOS`]) or `bumped-rig` (the paper's
    /// scene; after the first approach the robot backs away 300 mm and the rig moves by
    /// (30, −20, 90) mm, no rotation, before a second approach), the any-rig scenarios
    /// ([`Self::any_rig`]), `same-hue-room` and `same-hue-jpeg` (same-hue objects besides
    /// the mark, see [`Self::same_hue`]), `transit` (the paper's scene filmed while it
    /// moves: 3 frames in transit per move, see [`RenderScenario::transit_frames`]),
    /// `transit-lag1` and `transit-lag2` (the same with the robot's readings 1 and 2
    /// frames late, see [`RenderScenario::reading_lag_frames`]), `transit-interlaced`
    /// and `pal-transit` (interlaced, see [`RenderScenario::interlaced`]: the paper's
    /// frames and PAL's, 3 frames in transit, readings a frame late), `pal-transit-lag2`
    /// (two frames late) and `pal-transit-progressive` (PAL, progressive, a frame late),
    /// the PAL ones with a 20 ms shutter per field (frame) that smears the moving mark
    /// (see [`RenderScenario::shutter_s`]), and `transit-blur` (the paper's frames,
    /// progressive, a frame late, the shutter open the whole 40 ms frame).
    pub fn by_name(name: &str) -> Option<Self> {
        let paper = Scenario::paper();
        let base = |scene: Scenario| Self {
            scene,
            render: RenderConfig::default(),
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
            arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
            bump: None,
            transit_frames: 0,
            reading_lag_frames: 0,
            interlaced: false,
            shutter_s: 0.0,
        };
        match name {
            "paper" => Some(base(paper)),
            // Filmed while it moves: the paper's scene with 3 frames in transit
            // per move, progressive frames, square pixels, readings on time.
            "transit" => Some(Self {
                transit_frames: 3,
                ..base(Scenario {
                    name: "transit".into(),
                    ..paper
                })
            }),
            // The same with the robot's readings one or two frames (40, 80 ms) late.
            "transit-lag1" | "transit-lag2" => Some(Self {
                transit_frames: 3,
                reading_lag_frames: if name == "transit-lag1" { 1 } else { 2 },
                ..base(Scenario {
                    name: name.into(),
                    ..paper
                })
            }),
            "bumped-rig"
            | "bumped-rig-100"
            | "bumped-rig-turned"
            | "bumped-rig-still"
            | "bumped-mid-approach"
            | "bumped-early" => Some(Self::bumped(name)),
            "second-rig" => {
                let rig = StereoRig {
                    left: Camera {
                        ku: 820.0,
                        kv: 818.0,
                        u0: 331.0,
                        v0: 228.0,
                        yaw_rad: 0.02,
                        k1: 0.0,
                        k2: 0.0,
                    },
                    right: Camera {
                        ku: 820.0,
                        kv: 818.0,
                        u0: 309.0,
                        v0: 251.0,
                        yaw_rad: -0.02,
                        k1: 0.0,
                        k2: 0.0,
                    },
                    baseline_mm: 120.0,
                };
                Some(base(Scenario {
                    name: "second-rig".into(),
                    rig,
                    ..paper
                }))
            }
            "distortion" => {
                let mut rig = paper.rig;
                rig.left.k1 = -0.15;
                rig.right.k1 = -0.15;
                let r = paper.rig_from_robot;
                let t = paper.robot_origin_rig_mm;
                // Target in the lower-right quadrant of the images, start near the right
                // edge: the marks are far from the principal points, where k1 = −0.15
                // bends the image most.
                let target_rig = Vector3::new(200.0, 190.0, 1450.0);
                let start_rig = Vector3::new(150.0, 40.0, 900.0);
                let scene = Scenario {
                    name: "distortion".into(),
                    rig,
                    target_robot_mm: r.transpose() * (target_rig - t),
                    start_robot_mm: r.transpose() * (start_rig - t),
                    ..paper
                };
                Some(base(scene))
            }
            "cluttered-jpeg" => {
                let render = RenderConfig {
                    clutter: ClutterConfig {
                        count: 6,
                        ..ClutterConfig::default()
                    },
                    ramp: LightingRamp {
                        spatial_amplitude: 0.2,
                        ..LightingRamp::default()
                    },
                    encoding: ImageEncoding::Jpeg {
                        quality: 85,
                        chroma: ChromaSampling::Half,
                    },
                    ..RenderConfig::default()
                };
                Some(Self::paper_scene_as("cluttered-jpeg".into(), render))
            }
            "rough-hand-eye" | "rough-hand-eye-10" | "rough-hand-eye-x" | "unknown-hand-eye" | "pal" => {
                Self::any_rig(name)
            }
            "same-hue-room" | "same-hue-jpeg" | "same-hue-workspace" => Some(Self::same_hue(name)),
            "transit-interlaced" | "transit-blur" | "pal-transit" | "pal-transit-lag2" | "pal-transit-progressive" => {
                Self::filmed(name)
            }
            _ => Self::photo(name.strip_prefix("photo")?),
        }
    }

    /// The scenarios of a rig the user knows little of:
    /// - `rough-hand-eye`: the paper's rig; recording.json states eq. (39)'s rotation,
    ///   the true one is turned 6° further about the rig's Y axis (a rig set up by hand);
    /// - `rough-hand-eye-10`: the second rig (`second-rig`'s), 10° about the tilted axis
    ///   (1, 0, 1)/√2 of the rig;
    /// - `rough-hand-eye-x`: the second rig, 6° about the rig's X axis;
    /// - `unknown-hand-eye`: the paper's rig and rotation, stated `"unknown"`;
    /// - `pal`: a CCIR 601 frame grabber's 720×576 frames, pixels 59:54 wide (ku/kv =
    ///   54/59: kv = 1000 px, ku = 1000·54/59 ≈ 915.3 px), the principal points near
    ///   the new centre, and the chroma low-passed along rows (σ = 1.6 px).
    ///
    /// The target and the start stay where the paper's scene has them in the rig frame
    /// (both in view); only their robot-frame coordinates follow the true rotation.
    fn any_rig(name: &str) -> Option<Self> {
        let paper = Self::by_name("paper")?;
        let stated = crate::sim::point::paper_rig_from_robot();
        let turned = |scene: Scenario, axis: Vector3<f64>, deg: f64| {
            let delta = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians());
            let truth = delta.into_inner() * stated;
            let t = scene.robot_origin_rig_mm;
            let (target_rig, start_rig) = (scene.target_rig_mm(), scene.rig_from_robot_point(&scene.start_robot_mm));
            Scenario {
                name: name.into(),
                rig_from_robot: truth,
                stated_rig_from_robot: Some(stated),
                target_robot_mm: truth.transpose() * (target_rig - t),
                start_robot_mm: truth.transpose() * (start_rig - t),
                ..scene
            }
        };
        let second_rig = Self::by_name("second-rig")?.scene;
        let scene = match name {
            "rough-hand-eye" => turned(paper.scene.clone(), Vector3::y(), 6.0),
            "rough-hand-eye-10" => turned(second_rig, Vector3::new(1.0, 0.0, 1.0), 10.0),
            "rough-hand-eye-x" => turned(second_rig, Vector3::x(), 6.0),
            "unknown-hand-eye" => Scenario {
                name: name.into(),
                stated_rig_from_robot: None,
                ..paper.scene.clone()
            },
            "pal" => {
                let (kv, ku) = (1000.0, 1000.0 * 54.0 / 59.0);
                let camera = |u0: f64, v0: f64, yaw_rad: f64| Camera {
                    ku,
                    kv,
                    u0,
                    v0,
                    yaw_rad,
                    k1: 0.0,
                    k2: 0.0,
                };
                // The paper's offsets from the centre (322 − 320, 238 − 240, …) about
                // 720×576's (360, 288).
                let rig = StereoRig {
                    left: camera(362.0, 286.0, 0.004),
                    right: camera(357.0, 291.0, -0.003),
                    baseline_mm: 150.0,
                };
                let render = RenderConfig {
                    width: 720,
                    height: 576,
                    chroma_row_sigma_px: 1.6,
                    ..RenderConfig::default()
                };
                return Some(Self {
                    scene: Scenario {
                        name: name.into(),
                        rig,
                        image_size_px: (720, 576),
                        ..paper.scene.clone()
                    },
                    render,
                    ..paper
                });
            }
            _ => return None,
        };
        Some(Self { scene, ..paper })
    }

    /// The paper's geometry over a photograph with, of the mark's colour, four still
    /// objects larger and rounder than the mark near its path (a red ball, a red bin, a
    /// red lamp and a red-orange cone, as spheres 24–33 px in radius behind the markers)
    /// and a red cloth (a sphere 32 px in radius) swinging through the upper part of the
    /// view for 40 frames, from frame 12 on, 114 px either way. `same-hue-room`: over
    /// `chelsea`, PNG; `same-hue-jpeg`: over `rocket`, 4:2:0 JPEG q85. Those are behind
    /// the working space (2.0–2.4 m); `same-hue-workspace` (over `astronaut`, PNG) has them
    /// in it instead, at the depths the mark passes through (1.2–1.45 m: a ball beside the
    /// target, a cone and a lamp near the path, 28–37 px in radius, and a cloth swinging
    /// below the path, ±125 px). Every object stays clear of the markers' paths by more
    /// than 20 px in both views.
    fn same_hue(name: &str) -> Self {
        // Placed by their left-view pixel (u, v) at depth Z through the paper's rig
        // (ku 1000 px, u0 322, v0 238, camera 1 at X = −75 mm): X = (u − 322) Z / 1000 − 75,
        // Y = (v − 238) Z / 1000; right-view u ≈ u − 5 − 150 000 / Z.
        let at = |u: f64, v: f64, z: f64| [(u - 322.0) * z / 1000.0 - 75.0, (v - 238.0) * z / 1000.0, z];
        let still = |centre_rig_mm, radius_mm, rgb| DistractorSphere {
            centre_rig_mm,
            radius_mm,
            rgb,
            swing: None,
        };
        let swinging = |sphere: DistractorSphere, amplitude_x_mm: f64| DistractorSphere {
            swing: Some(Swing {
                amplitude_mm: [amplitude_x_mm, 0.0, 0.0],
                period_frames: 40.0,
                first_frame: 12,
                frames: 40,
            }),
            ..sphere
        };
        let distractors = if name == "same-hue-workspace" {
            // In the working space, between the mark's start (Z ≈ 1050 mm) and the target
            // (≈ 1450 mm): a red ball on the table beside the target, an orange cone and a
            // red lamp near the path, and a cloth swinging below it (±125 px).
            vec![
                still(at(520.0, 300.0, 1450.0), 40.0, [200, 30, 30]), // ball
                still(at(190.0, 150.0, 1250.0), 45.0, [220, 70, 30]), // cone, hue 13°
                still(at(560.0, 140.0, 1350.0), 50.0, [230, 40, 60]), // lamp
                swinging(still(at(470.0, 440.0, 1200.0), 50.0, [190, 20, 40]), 150.0), // cloth
            ]
        } else {
            vec![
                still(at(150.0, 200.0, 2000.0), 60.0, [200, 30, 30]), // ball
                still(at(480.0, 330.0, 2400.0), 80.0, [170, 25, 35]), // bin
                still(at(200.0, 130.0, 2200.0), 50.0, [230, 40, 60]), // lamp
                still(at(130.0, 440.0, 2300.0), 55.0, [220, 70, 30]), // cone, hue 13°
                swinging(still(at(470.0, 100.0, 2200.0), 70.0, [190, 20, 40]), 250.0), // cloth
            ]
        };
        let (photo, encoding) = match name {
            "same-hue-jpeg" => (
                "rocket",
                ImageEncoding::Jpeg {
                    quality: 85,
                    chroma: ChromaSampling::Half,
                },
            ),
            "same-hue-workspace" => ("astronaut", ImageEncoding::Png),
            _ => ("chelsea", ImageEncoding::Png),
        };
        let render = RenderConfig {
            photo: Some(PhotoBackground {
                image: photo.into(),
                ..PhotoBackground::default()
            }),
            encoding,
            distractors,
            ..RenderConfig::default()
        };
        Self::paper_scene_as(name.into(), render)
    }

    /// `bumped-rig` (after the first approach the robot backs away 300 mm and the rig
    /// moves by (30, −20, 90) mm), and its variants: `bumped-rig-100` (100 mm the other
    /// way), `bumped-rig-turned` (the first move, the rig also turned 3° about its
    /// vertical axis Y), and `bumped-mid-approach` / `bumped-early` (the first move while
    /// the approach's 6th / 4th step is under way, no retreat: one approach).
    fn bumped(name: &str) -> Self {
        Self {
            bump: Some(RigBump {
                retreat_mm: 300.0,
                retreat_steps: 3,
                translation_rig_mm: if name == "bumped-rig-100" {
                    Vector3::new(-50.0, 30.0, -80.0)
                } else {
                    Vector3::new(30.0, -20.0, 90.0)
                },
                rotation_rig_rad: if name == "bumped-rig-turned" {
                    Vector3::new(0.0, 3.0_f64.to_radians(), 0.0)
                } else {
                    Vector3::zeros()
                },
                with_step: match name {
                    "bumped-mid-approach" => Some(6),
                    "bumped-early" => Some(4),
                    _ => None,
                },
                still_frames: if name == "bumped-rig-still" { 4 } else { 0 },
            }),
            ..Self::paper_scene_as(name.into(), RenderConfig::default())
        }
    }

    /// Filmed while it moves, 3 frames in transit per move, the readings one frame late
    /// (two: `pal-transit-lag2`): on an interlaced camera, the paper's scene (square
    /// pixels, `transit-interlaced`) or PAL frames (`pal-transit`, `pal-transit-lag2`);
    /// `pal-transit-progressive` with progressive frames; `transit-blur`, the paper's
    /// scene on a progressive camera whose shutter is open the whole frame (40 ms: the
    /// most a 25 Hz camera smears a move).
    fn filmed(name: &str) -> Option<Self> {
        let base = if name.starts_with("pal") { "pal" } else { "paper" };
        let mut s = Self::by_name(base)?;
        s.scene.name = name.into();
        s.transit_frames = 3;
        s.reading_lag_frames = if name == "pal-transit-lag2" { 2 } else { 1 };
        s.interlaced = matches!(name, "transit-interlaced" | "pal-transit" | "pal-transit-lag2");
        s.shutter_s = match name {
            "transit-blur" => 0.040,
            // A PAL camera integrates each field (each frame, progressive at 1/50 s) for
            // 20 ms: the mark in transit is smeared over its path meanwhile.
            "transit-interlaced" => 0.0,
            _ => 0.020,
        };
        Some(s)
    }

    /// The paper's scene named `name`, its frames rendered with `render`, with the
    /// pre-grasp goal.
    fn paper_scene_as(name: String, render: RenderConfig) -> Self {
        Self {
            scene: Scenario {
                name,
                ..Scenario::paper()
            },
            render,
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
            arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
            bump: None,
            transit_frames: 0,
            reading_lag_frames: 0,
            interlaced: false,
            shutter_s: 0.0,
        }
    }

    /// The paper's geometry over a bundled photograph: `""` (astronaut) or `-NAME`. The
    /// photographs hold large red, orange and yellow regions, some touching the border,
    /// some not round, some small and round-ish; the markers' paths stay clear of them.
    fn photo(suffix: &str) -> Option<Self> {
        let name = match suffix {
            "" => "astronaut",
            s => s.strip_prefix('-')?,
        };
        BUNDLED_PHOTOS.iter().find(|(n, _)| *n == name)?;
        let render = RenderConfig {
            photo: Some(PhotoBackground {
                image: name.into(),
                ..PhotoBackground::default()
            }),
            ..RenderConfig::default()
        };
        Some(Self::paper_scene_as(format!("photo-{name}"), render))
    }
}
