//! The marker detections drawn into a copy of a frame, for viewers that cannot overlay
//! `foxglove_msgs/ImageAnnotations` themselves (`rerun mcap convert` imports no 2-D
//! annotation message): the MCAP log's `/stereo/{left,right}/annotated/compressed`.

use image::{Rgb, RgbImage};

use crate::vision::Blob;

/// The target's ring colour (yellow, as in the annotations).
pub(super) const TARGET_RGB: Rgb<u8> = Rgb([255, 217, 0]);
/// The end-effector's ring colour (red, as in the annotations).
pub(super) const END_EFFECTOR_RGB: Rgb<u8> = Rgb([255, 26, 26]);
/// The centre cross (black: visible on both marks).
const CROSS_RGB: Rgb<u8> = Rgb([0, 0, 0]);

/// Gap between a mark's edge and its ring, pixels: the ring lies on the background, so a
/// yellow ring shows around a yellow ball.
const RING_GAP_PX: f64 = 3.0;
/// Half the ring's thickness, pixels.
const RING_HALF_WIDTH_PX: f64 = 1.0;
/// Half the length of a centre cross's arms, pixels.
const CROSS_ARM_PX: i64 = 3;

/// `image` with a ring around each blob (just outside the disc of its area) and a cross
/// at each centroid.
pub(super) fn annotated(image: &RgbImage, target: &Blob, end_effector: &Blob) -> RgbImage {
    let mut out = image.clone();
    for (blob, colour) in [(target, TARGET_RGB), (end_effector, END_EFFECTOR_RGB)] {
        let radius = super::mcap_msgs::blob_radius_px(blob) + RING_GAP_PX;
        ring(&mut out, blob.centroid.u, blob.centroid.v, radius, colour);
        cross(&mut out, blob.centroid.u, blob.centroid.v);
    }
    out
}

/// Pixels whose centre is within `RING_HALF_WIDTH_PX` of the circle of `radius` about
/// (u, v) (pixel centres at integers), clipped to the image.
fn ring(img: &mut RgbImage, u: f64, v: f64, radius: f64, colour: Rgb<u8>) {
    let reach = radius + RING_HALF_WIDTH_PX;
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    let x0 = ((u - reach).floor() as i64).max(0);
    let x1 = ((u + reach).ceil() as i64).min(w - 1);
    let y0 = ((v - reach).floor() as i64).max(0);
    let y1 = ((v + reach).ceil() as i64).min(h - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f64 - u).powi(2) + (y as f64 - v).powi(2)).sqrt();
            if (d - radius).abs() <= RING_HALF_WIDTH_PX {
                img.put_pixel(x as u32, y as u32, colour);
            }
        }
    }
}

/// A plus sign at the pixel nearest (u, v), clipped to the image.
fn cross(img: &mut RgbImage, u: f64, v: f64) {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    let (cx, cy) = (u.round() as i64, v.round() as i64);
    for k in -CROSS_ARM_PX..=CROSS_ARM_PX {
        for (x, y) in [(cx + k, cy), (cx, cy + k)] {
            if (0..w).contains(&x) && (0..h).contains(&y) {
                img.put_pixel(x as u32, y as u32, CROSS_RGB);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logging::mcap_msgs::tests::blob;

    #[test]
    fn rings_surround_each_mark_and_leave_the_rest_of_the_frame_alone() {
        let grey = Rgb([128, 128, 128]);
        let img = RgbImage::from_pixel(200, 120, grey);
        // Area 314 px: a disc of radius 10 px; the ring is at 13 px.
        let out = annotated(&img, &blob(50.0, 60.0, 314), &blob(150.0, 60.0, 314));
        let r = (314.0 / std::f64::consts::PI).sqrt() + RING_GAP_PX;
        let on_ring = (50.0 + r).round() as u32;
        assert_eq!(*out.get_pixel(on_ring, 60), TARGET_RGB);
        assert_eq!(*out.get_pixel(150, 60 - r.round() as u32), END_EFFECTOR_RGB);
        assert_eq!(*out.get_pixel(50, 60), CROSS_RGB);
        // Inside the mark (off the cross) and far from both: untouched.
        assert_eq!(*out.get_pixel(55, 55), grey);
        assert_eq!(*out.get_pixel(100, 10), grey);
        // The input is not drawn on.
        assert_eq!(*img.get_pixel(50, 60), grey);
    }

    #[test]
    fn marks_at_the_border_are_clipped_not_a_panic() {
        let img = RgbImage::new(40, 30);
        let out = annotated(&img, &blob(0.0, 0.0, 400), &blob(39.4, 29.6, 2000));
        assert_eq!(out.dimensions(), (40, 30));
        assert_eq!(*out.get_pixel(0, 0), CROSS_RGB);
    }
}
