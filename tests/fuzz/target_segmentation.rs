//! Target `segmentation`: arbitrary pixels into the marker detection.
//!
//! Input: `[width u16][height u16][24 config bytes][right-image mode u8][RGB pixels…]`
//! (pixels missing from a short input are black; the image is cut to 2^20 pixels).
//! Generated images: sizes from 0×n and 1×1 to 640×480 and 3×2000; backgrounds plain,
//! noisy or graded; discs, rings, boxes, lines, checkerboards and pixel noise in marker
//! colours (both markers, hues across the red wrap, colours at the saturation and value
//! thresholds), twins of equal size, blobs cut by the border, an image all one colour.
//! The configuration is a random valid one (any hue range, thresholds, areas, border
//! margin up to u32::MAX).
//!
//! Checks: no panic; a found blob has a finite centroid inside the image, its box inside
//! the image, 1 ≤ area ≤ its box, roundness and confidence in [0, 1]; a skip has a
//! one-line reason and finite numbers.

use image::{Rgb, RgbImage};
use stereoservo::config::AppConfig;
use stereoservo::vision::{Blob, ColorClass, MarkerError, VisionConfig, detect_both, detect_markers};

use crate::Depth;
use crate::common::{Input, note, one_line, reach};
use crate::mutate::{Rng, havoc};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// A case is a clean scene when: it is a scene (1/2) without the distractor shape (2/3),
/// its discs apart (the placement retries 20 times; the smallest image, 64×48, has room
/// for the largest discs side by side only sometimes, so this is taken as 1/2 at worst),
/// the default colour classes (3/4), no area limits drawn (2/3) nor a border margin (4/5),
/// and no byte havoc (7/8): 1/2 · 2/3 · 1/2 · 3/4 · 2/3 · 4/5 · 7/8 = 0.0583. Both its
/// markers are then found in the left image; in the right one too when it is the same
/// image or its mirror (2 + 1 of the 7 modes): 0.025.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "both markers found in the left image",
        p_min: 0.058,
    },
    Depth {
        name: "markers found in both images",
        p_min: 0.025,
    },
];

const HEADER: usize = 29;
const MAX_PIXELS: usize = 1 << 20;

const PALETTE: &[[u8; 3]] = &[
    [230, 200, 30],
    [200, 25, 25],
    [255, 0, 40],
    [255, 40, 0],
    [210, 35, 30],
    [230, 200, 40],
    [120, 110, 80],
    [60, 40, 40],
    [40, 40, 26],
    [41, 30, 27],
    [255, 255, 255],
    [0, 0, 0],
    [110, 110, 110],
    [255, 255, 0],
    [255, 0, 0],
    [0, 255, 0],
];

fn colour(rng: &mut Rng) -> [u8; 3] {
    if rng.one_in(5) {
        [rng.byte(), rng.byte(), rng.byte()]
    } else {
        *rng.pick(PALETTE)
    }
}

fn size(rng: &mut Rng) -> (u32, u32) {
    let n = |rng: &mut Rng| rng.range(1, 64) as u32;
    match rng.below(12) {
        0 => (0, n(rng)),
        1 => (n(rng), 0),
        2 => (1, 1),
        3 => (1, n(rng) * 8),
        4 => (n(rng) * 8, 1),
        5 => (rng.range(2, 8) as u32, rng.range(2, 8) as u32),
        6 => *rng.pick(&[(2000, 3), (3, 2000), (640, 480), (4096, 2)]),
        _ => (rng.range(8, 200) as u32, rng.range(8, 160) as u32),
    }
}

/// `p` ← (1 − a)·p + a·c.
fn blend(p: &mut [u8; 3], c: [u8; 3], a: f64) {
    for (v, c) in p.iter_mut().zip(c) {
        *v = (f64::from(*v) * (1.0 - a) + f64::from(c) * a) as u8;
    }
}

/// Draws one shape of a marker-like colour.
fn shape(rng: &mut Rng, img: &mut RgbImage) {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let c = colour(rng);
    let (cx, cy) = (rng.unit() * w, rng.unit() * h);
    let r = match rng.below(4) {
        0 => rng.unit() * 2.0,
        1 => rng.unit() * w.max(h),
        _ => 2.0 + rng.unit() * 20.0,
    };
    let kind = rng.below(7);
    let inner = r * rng.unit();
    let twin = rng.unit() * w;
    for (x, y, p) in img.enumerate_pixels_mut() {
        let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
        let d = (fx - cx).hypot(fy - cy);
        let hit = match kind {
            0 => d <= r,
            1 => d <= r && d >= inner,
            2 => (fx - cx).abs() <= r && (fy - cy).abs() <= inner,
            3 => (fx - cx).abs() < 0.5 || (fy - cy).abs() < 0.5,
            4 => d <= r && (x + y) % 2 == 0,
            5 => d <= r || (fx - twin).hypot(fy - cy) <= r,
            _ => {
                // An anti-aliased disc.
                let a = (r + 0.5 - d).clamp(0.0, 1.0);
                if a > 0.0 {
                    blend(&mut p.0, c, a);
                }
                false
            }
        };
        if hit {
            *p = Rgb(c);
        }
    }
}

/// An anti-aliased disc of `c` (a specular highlight inside it, sometimes).
fn disc(img: &mut RgbImage, (cx, cy, r): (f64, f64, f64), c: [u8; 3], highlight: bool) {
    for (x, y, p) in img.enumerate_pixels_mut() {
        let d = (f64::from(x) - cx).hypot(f64::from(y) - cy);
        let a = (r + 0.5 - d).clamp(0.0, 1.0);
        if a > 0.0 {
            let c = if highlight && (f64::from(x) - cx + r / 3.0).hypot(f64::from(y) - cy + r / 3.0) < r / 4.0 {
                [255, 255, 255]
            } else {
                c
            };
            blend(&mut p.0, c, a);
        }
    }
}

/// Both markers in view on a grey background, as in a recording (with distractors
/// sometimes): the detection gets past segmentation to selection and refinement.
fn scene(rng: &mut Rng) -> RgbImage {
    let (w, h) = (rng.range(64, 320) as u32, rng.range(48, 240) as u32);
    let g = rng.range(80, 150) as u8;
    let noise = rng.below(12) as i32;
    let mut img = RgbImage::from_fn(w, h, |_, _| {
        let n = if noise > 0 {
            rng.below(2 * noise as usize + 1) as i32 - noise
        } else {
            0
        };
        let v = (i32::from(g) + n).clamp(0, 255) as u8;
        Rgb([v, v, v])
    });
    let place = |rng: &mut Rng, r: f64| {
        let x = r + 3.0 + rng.unit() * (f64::from(w) - 2.0 * r - 6.0).max(0.0);
        let y = r + 3.0 + rng.unit() * (f64::from(h) - 2.0 * r - 6.0).max(0.0);
        (x, y, r)
    };
    let ry = 4.5 + rng.unit() * 20.0;
    let rr = 4.5 + rng.unit() * 12.0;
    let yellow = place(rng, ry);
    // Apart when there is room (a few tries), so that neither disc cuts the other.
    let mut red = place(rng, rr);
    for _ in 0..20 {
        if (red.0 - yellow.0).hypot(red.1 - yellow.1) > ry + rr + 3.0 {
            break;
        }
        red = place(rng, rr);
    }
    let hl = rng.one_in(2);
    disc(
        &mut img,
        yellow,
        *rng.pick(&[[230, 200, 30], [230, 200, 40], [200, 170, 20]]),
        hl,
    );
    disc(
        &mut img,
        red,
        *rng.pick(&[[200, 25, 25], [210, 35, 30], [255, 0, 40]]),
        false,
    );
    if rng.one_in(3) {
        shape(rng, &mut img);
    }
    img
}

fn image(rng: &mut Rng) -> RgbImage {
    if rng.one_in(2) {
        return scene(rng);
    }
    let (w, h) = size(rng);
    let bg = colour(rng);
    let mut img = RgbImage::from_pixel(w, h, Rgb(bg));
    match rng.below(5) {
        0 => img
            .pixels_mut()
            .for_each(|p| *p = Rgb([rng.byte(), rng.byte(), rng.byte()])),
        1 => {
            let pal: Vec<[u8; 3]> = (0..rng.range(2, 4)).map(|_| colour(rng)).collect();
            img.pixels_mut().for_each(|p| *p = Rgb(*rng.pick(&pal)));
        }
        2 => {
            for (x, y, p) in img.enumerate_pixels_mut() {
                *p = Rgb([(x * 7) as u8, (y * 5) as u8, ((x + y) * 3) as u8]);
            }
        }
        _ => {}
    }
    if w * h <= 200 * 160 {
        for _ in 0..rng.below(8) {
            shape(rng, &mut img);
        }
    }
    img
}

fn class_bytes(rng: &mut Rng, out: &mut Vec<u8>) {
    for _ in 0..2 {
        out.extend_from_slice(&(rng.below(3600) as u16).to_le_bytes());
    }
    out.push(rng.byte());
    out.push(rng.byte());
}

pub fn generate(rng: &mut Rng) -> Input {
    let img = image(rng);
    let mut out = Vec::with_capacity(HEADER + img.as_raw().len());
    out.extend_from_slice(&(img.width() as u16).to_le_bytes());
    out.extend_from_slice(&(img.height() as u16).to_le_bytes());
    class_bytes(rng, &mut out);
    class_bytes(rng, &mut out);
    let flags = if rng.one_in(4) {
        rng.byte()
    } else {
        // The default colour classes, mostly: the markers can be found.
        0b11 | (rng.byte() & 0b10_0000) | if rng.one_in(3) { 0b100 } else { 0 } | if rng.one_in(5) { 0b1000 } else { 0 }
    };
    out.push(flags);
    out.extend_from_slice(&rng.bytes(11));
    out.push(rng.byte() & 0xf8 | *rng.pick(&[0u8, 0, 2, 2, 4, 5, 6]));
    out.extend_from_slice(img.as_raw());
    if rng.one_in(8) {
        havoc(rng, &mut out, 4);
    }
    Input::Bytes(out)
}

fn class_of(c: &[u8]) -> ColorClass {
    let deg = |lo: u8, hi: u8| f64::from(u16::from_le_bytes([lo, hi]) % 3600) / 10.0;
    ColorClass {
        hue_min_deg: deg(c[0], c[1]),
        hue_max_deg: deg(c[2], c[3]),
        min_saturation: f64::from(c[4]) / 255.0,
        min_value: c[5],
    }
}

/// The vision configuration coded in the input (the default one when it would not
/// validate).
fn config(c: &[u8]) -> VisionConfig {
    let d = VisionConfig::default();
    let flags = c[12];
    let mut v = VisionConfig {
        target: if flags & 1 == 0 {
            class_of(&c[0..6])
        } else {
            d.target.clone()
        },
        end_effector: if flags & 2 == 0 {
            class_of(&c[6..12])
        } else {
            d.end_effector.clone()
        },
        ..d.clone()
    };
    if flags & 4 != 0 {
        v.min_area_px = 1 + u32::from(u16::from_le_bytes([c[13], c[14]])) % 400;
        v.max_area_px = v
            .min_area_px
            .saturating_add(u32::from_le_bytes([c[15], c[16], c[17], c[18]]) >> (c[19] % 32));
        v.min_roundness = f64::from(c[20]) / 255.0;
        v.ambiguity_ratio = f64::from(c[21]) / 255.0;
    }
    if flags & 8 != 0 {
        v.border_margin_px = if flags & 16 != 0 {
            u32::MAX - u32::from(c[22])
        } else {
            u32::from(c[22])
        };
    }
    v.soft_edges = flags & 32 == 0;
    let valid = AppConfig {
        vision: v.clone(),
        ..AppConfig::default()
    }
    .validate()
    .is_ok();
    if valid { v } else { d }
}

fn decode(bytes: &[u8]) -> (RgbImage, RgbImage, VisionConfig) {
    let mut b = bytes.to_vec();
    if b.len() < HEADER {
        b.resize(HEADER, 0);
    }
    let mut w = u32::from(u16::from_le_bytes([b[0], b[1]]));
    let mut h = u32::from(u16::from_le_bytes([b[2], b[3]]));
    if (w as usize) * (h as usize) > MAX_PIXELS {
        h = (MAX_PIXELS / w.max(1) as usize) as u32;
        w = w.min(MAX_PIXELS as u32);
    }
    let cfg = config(&b[4..28]);
    let mode = b[28];
    let mut px = b[HEADER..].to_vec();
    px.resize((w * h * 3) as usize, 0);
    let left = RgbImage::from_raw(w, h, px).expect("sized");
    let right = match mode & 7 {
        2 | 3 => {
            let k = u32::from(mode >> 3) % 16;
            RgbImage::from_fn(w, h, |x, y| *left.get_pixel((x + k) % w, y))
        }
        4 => image::imageops::flip_horizontal(&left),
        5 => RgbImage::from_pixel(1, 1, Rgb([230, 200, 30])),
        6 => RgbImage::new(0, 0),
        _ => left.clone(),
    };
    (left, right, cfg)
}

fn check_blob(what: &str, b: &Blob, img: &RgbImage) -> Result<(), String> {
    let (w, h) = (img.width(), img.height());
    let (u, v) = (b.centroid.u, b.centroid.v);
    let bad = |why: &str| Err(format!("{what}: {why}: {b:?} in a {w}×{h} image"));
    if !(u.is_finite() && v.is_finite()) || u < -1.0 || v < -1.0 || u > f64::from(w) || v > f64::from(h) {
        return bad("centroid outside the image");
    }
    if b.min_x > b.max_x || b.min_y > b.max_y || b.max_x >= w || b.max_y >= h {
        return bad("box outside the image");
    }
    let box_area = u64::from(b.max_x - b.min_x + 1) * u64::from(b.max_y - b.min_y + 1);
    if b.area_px == 0 || u64::from(b.area_px) > box_area {
        return bad("area not within its box");
    }
    if !(0.0..=1.0).contains(&b.roundness) || !(0.0..=1.0).contains(&b.confidence) {
        return bad("roundness or confidence outside [0, 1]");
    }
    Ok(())
}

fn check_error(what: &str, e: &MarkerError) -> Result<(), String> {
    one_line(what, &e.to_string())?;
    match e {
        MarkerError::NotRound { roundness } if !roundness.is_finite() => Err(format!("{what}: {e:?}")),
        _ => Ok(()),
    }
}

pub fn execute(input: &Input) -> Result<(), String> {
    let (left, right, cfg) = decode(input.bytes());
    for (name, img) in [("left", &left), ("right", &right)] {
        let (t, e) = detect_both(img, &cfg);
        if name == "left" && t.is_ok() && e.is_ok() {
            reach(1);
        }
        for (m, r) in [("target", t), ("end-effector", e)] {
            let what = format!("{m} in {name} image");
            match r {
                Ok(b) => check_blob(&what, &b, img)?,
                Err(e) => check_error(&what, &e)?,
            }
        }
    }
    match detect_markers(&left, &right, &cfg) {
        Ok(d) => {
            check_blob("target left", &d.target_left, &left)?;
            check_blob("end-effector left", &d.end_effector_left, &left)?;
            check_blob("target right", &d.target_right, &right)?;
            check_blob("end-effector right", &d.end_effector_right, &right)?;
            note("markers found in both images", 1);
            reach(2);
            if !d.min_confidence().is_finite() {
                return Err("min_confidence not finite".into());
            }
            Ok(())
        }
        Err(skip) => {
            note("frame skipped", 1);
            one_line("frame skip", &skip.to_string())?;
            check_error("frame skip", &skip.reason)
        }
    }
}
