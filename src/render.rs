//! Anti-aliased frames of the two plants, drawn with tiny-skia (no windowing,
//! no Python): the pendulum or the cart and pole, an arrow for the applied
//! input and one for the disturbance, and the time in seven-segment digits.
//!
//! Frames are `height × width × 3` RGB bytes, row-major, as Gymnasium's
//! `render_mode="rgb_array"` returns them.

use nalgebra::SVector;
use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

use crate::error::{Error, Result};
use crate::plant::{CartPole, Pendulum};

/// What a frame shows besides the state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overlay {
    /// The input applied over the last step (physical units).
    pub u: f64,
    /// The actuator limit (the input arrow is full length at `|u| = u_max`).
    pub u_max: f64,
    /// The disturbance at the start of the last step.
    pub d: f64,
    /// The disturbance scale for its arrow (full length at `|d| = d_scale`).
    pub d_scale: f64,
    /// The time shown (s).
    pub t: f64,
}

/// The smallest and largest frame sides accepted (pixels).
pub const SIZE_RANGE: (u32, u32) = (16, 4096);

const BG: (u8, u8, u8) = (250, 250, 247);
const INK: (u8, u8, u8) = (40, 40, 48);
const ROD: (u8, u8, u8) = (204, 120, 60);
const INPUT: (u8, u8, u8) = (32, 110, 200);
const DIST: (u8, u8, u8) = (200, 40, 60);

struct Canvas {
    pm: Pixmap,
}

fn paint(c: (u8, u8, u8)) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(c.0, c.1, c.2, 255));
    p.anti_alias = true;
    p
}

impl Canvas {
    fn new(width: u32, height: u32) -> Result<Self> {
        for (name, v) in [("width", width), ("height", height)] {
            if !(SIZE_RANGE.0..=SIZE_RANGE.1).contains(&v) {
                return Err(Error::param(
                    name,
                    v,
                    format!("must be in [{}, {}] pixels", SIZE_RANGE.0, SIZE_RANGE.1),
                ));
            }
        }
        let mut pm =
            Pixmap::new(width, height).ok_or_else(|| Error::param("width", width, "cannot allocate"))?;
        pm.fill(Color::from_rgba8(BG.0, BG.1, BG.2, 255));
        Ok(Canvas { pm })
    }

    fn line(&mut self, a: (f32, f32), b: (f32, f32), width: f32, c: (u8, u8, u8)) {
        if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
            return;
        }
        let mut pb = PathBuilder::new();
        pb.move_to(a.0, a.1);
        pb.line_to(b.0, b.1);
        if let Some(path) = pb.finish() {
            let stroke = Stroke {
                width,
                line_cap: LineCap::Round,
                ..Stroke::default()
            };
            self.pm
                .stroke_path(&path, &paint(c), &stroke, Transform::identity(), None);
        }
    }

    fn circle(&mut self, c: (f32, f32), r: f32, col: (u8, u8, u8)) {
        if let Some(path) = PathBuilder::from_circle(c.0, c.1, r) {
            self.pm
                .fill_path(&path, &paint(col), FillRule::Winding, Transform::identity(), None);
        }
    }

    fn rect(&mut self, x: f32, y: f32, w: f32, h: f32, col: (u8, u8, u8)) {
        if let Some(r) = tiny_skia::Rect::from_xywh(x, y, w, h) {
            self.pm.fill_rect(r, &paint(col), Transform::identity(), None);
        }
    }

    /// An arrow from `a` along `v` (pixels); nothing for a negligible length.
    fn arrow(&mut self, a: (f32, f32), v: (f32, f32), width: f32, c: (u8, u8, u8)) {
        let len = (v.0 * v.0 + v.1 * v.1).sqrt();
        if !(len > 1.0 && len.is_finite()) {
            return;
        }
        let b = (a.0 + v.0, a.1 + v.1);
        self.line(a, b, width, c);
        let (ux, uy) = (v.0 / len, v.1 / len);
        let head = (3.0 * width).min(len * 0.5);
        for s in [1.0f32, -1.0] {
            let p = (b.0 - head * (ux - 0.6 * s * uy), b.1 - head * (uy + 0.6 * s * ux));
            self.line(b, p, width, c);
        }
    }

    /// Seven-segment digits of `text` (digits, '.', '-') with top-left at `(x, y)`.
    fn digits(&mut self, text: &str, x: f32, y: f32, h: f32, c: (u8, u8, u8)) {
        // Segments a b c d e f g as (x0, y0, x1, y1) in a unit cell 0.5 × 1.
        const SEG: [(f32, f32, f32, f32); 7] = [
            (0.0, 0.0, 0.5, 0.0),
            (0.5, 0.0, 0.5, 0.5),
            (0.5, 0.5, 0.5, 1.0),
            (0.0, 1.0, 0.5, 1.0),
            (0.0, 0.5, 0.0, 1.0),
            (0.0, 0.0, 0.0, 0.5),
            (0.0, 0.5, 0.5, 0.5),
        ];
        const ON: [u8; 10] = [
            0b0111111, 0b0000110, 0b1011011, 0b1001111, 0b1100110, 0b1101101, 0b1111101, 0b0000111,
            0b1111111, 0b1101111,
        ];
        let w = h * 0.12;
        let mut cx = x;
        for ch in text.chars() {
            match ch {
                '0'..='9' => {
                    let bits = ON[ch as usize - '0' as usize];
                    for (i, s) in SEG.iter().enumerate() {
                        if bits & (1 << i) != 0 {
                            self.line((cx + s.0 * h, y + s.1 * h), (cx + s.2 * h, y + s.3 * h), w, c);
                        }
                    }
                    cx += 0.8 * h;
                }
                '.' => {
                    self.circle((cx, y + h), w * 0.7, c);
                    cx += 0.3 * h;
                }
                '-' => {
                    self.line((cx, y + 0.5 * h), (cx + 0.5 * h, y + 0.5 * h), w, c);
                    cx += 0.8 * h;
                }
                _ => cx += 0.5 * h,
            }
        }
    }

    fn time(&mut self, t: f64) {
        let h = (self.pm.height() as f32 * 0.06).max(6.0);
        let text = if t.is_finite() {
            format!("{t:.2}")
        } else {
            "-".into()
        };
        self.digits(&text, h * 0.6, h * 0.6, h, INK);
    }

    fn into_rgb(self) -> Vec<u8> {
        // The background is opaque, so premultiplied RGBA is plain RGBA here.
        self.pm
            .data()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect()
    }
}

fn unit(v: f64, scale: f64) -> f32 {
    if scale > 0.0 && v.is_finite() {
        (v / scale).clamp(-1.0, 1.0) as f32
    } else {
        0.0
    }
}

/// A frame of the pendulum at state `x = [θ, θ̇]` (θ from the downward position).
/// The input arrow is tangent at the bob (positive θ: counter-clockwise on
/// screen), the disturbance arrow tangent at mid-rod.
pub fn render_pendulum(
    _plant: &Pendulum,
    x: &SVector<f64, 2>,
    o: &Overlay,
    width: u32,
    height: u32,
) -> Result<Vec<u8>> {
    let mut cv = Canvas::new(width, height)?;
    let (w, h) = (width as f32, height as f32);
    let pivot = (w * 0.5, h * 0.4);
    let len = h.min(w) * 0.35;
    let th = x[0] as f32;
    let (s, c) = (th.sin(), th.cos());
    // Screen y points down: the downward pendulum hangs below the pivot, and a
    // positive θ swings it to the right.
    let bob = (pivot.0 + len * s, pivot.1 + len * c);
    cv.line(
        (pivot.0 - len * 0.3, pivot.1),
        (pivot.0 + len * 0.3, pivot.1),
        3.0,
        INK,
    );
    cv.line(pivot, bob, (len * 0.06).max(2.0), ROD);
    cv.circle(bob, (len * 0.1).max(3.0), ROD);
    cv.circle(pivot, (len * 0.03).max(2.0), INK);
    let tangent = (c, -s);
    let a = unit(o.u, o.u_max) * len * 0.6;
    cv.arrow(bob, (tangent.0 * a, tangent.1 * a), (len * 0.025).max(1.5), INPUT);
    let mid = (pivot.0 + 0.5 * len * s, pivot.1 + 0.5 * len * c);
    let dl = unit(o.d, o.d_scale) * len * 0.4;
    cv.arrow(mid, (tangent.0 * dl, tangent.1 * dl), (len * 0.02).max(1.5), DIST);
    cv.time(o.t);
    Ok(cv.into_rgb())
}

/// A frame of the cart-pole at `x = [x, ẋ, θ, θ̇]` (θ from upright), with the
/// track spanning `±x_threshold`.
pub fn render_cartpole(
    plant: &CartPole,
    x: &SVector<f64, 4>,
    o: &Overlay,
    x_threshold: f64,
    width: u32,
    height: u32,
) -> Result<Vec<u8>> {
    if !(x_threshold.is_finite() && x_threshold > 0.0) {
        return Err(Error::param("x_threshold", x_threshold, "must be finite and > 0"));
    }
    let mut cv = Canvas::new(width, height)?;
    let (w, h) = (width as f32, height as f32);
    let margin = w * 0.05;
    let scale = (w - 2.0 * margin) / (2.0 * x_threshold) as f32; // pixels per metre
    let track_y = h * 0.7;
    cv.line((margin, track_y), (w - margin, track_y), 2.0, INK);
    for end in [margin, w - margin] {
        cv.line((end, track_y - h * 0.03), (end, track_y + h * 0.03), 2.0, INK);
    }
    let cart_w = (w * 0.08).max(8.0);
    let cart_h = cart_w * 0.55;
    let cx = w * 0.5 + (x[0] as f32).clamp(-2.0 * x_threshold as f32, 2.0 * x_threshold as f32) * scale;
    let top = track_y - cart_h;
    cv.rect(cx - cart_w * 0.5, top, cart_w, cart_h, INK);
    // The pole is drawn with its physical length where that is visible, else at
    // least 30% of the frame height.
    let pole = (plant.length as f32 * scale).max(h * 0.3).min(h * 0.6);
    let th = x[2] as f32;
    let tip = (cx + pole * th.sin(), top - pole * th.cos());
    cv.line((cx, top), tip, (cart_w * 0.1).max(2.0), ROD);
    cv.circle((cx, top), (cart_w * 0.06).max(2.0), (120, 120, 120));
    let a = unit(o.u, o.u_max) * cart_w * 1.5;
    cv.arrow(
        (cx, top + cart_h * 0.5),
        (a, 0.0),
        (cart_w * 0.06).max(1.5),
        INPUT,
    );
    let dl = unit(o.d, o.d_scale) * pole * 0.4;
    let tangent = (th.cos(), th.sin());
    cv.arrow(
        tip,
        (tangent.0 * dl, tangent.1 * dl),
        (cart_w * 0.05).max(1.5),
        DIST,
    );
    cv.time(o.t);
    Ok(cv.into_rgb())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn overlay() -> Overlay {
        Overlay {
            u: 5.0,
            u_max: 10.0,
            d: 1.0,
            d_scale: 2.0,
            t: 1.25,
        }
    }

    /// The centroid of the rod-coloured pixels.
    fn rod_centroid(rgb: &[u8], w: usize) -> (f64, f64) {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for (i, p) in rgb.chunks_exact(3).enumerate() {
            if (p[0] as i32 - ROD.0 as i32).abs() < 8 && (p[1] as i32 - ROD.1 as i32).abs() < 8 {
                sx += (i % w) as f64;
                sy += (i / w) as f64;
                n += 1.0;
            }
        }
        (sx / n, sy / n)
    }

    #[test]
    fn pendulum_frame_follows_theta() {
        let p = Pendulum::default();
        let down = render_pendulum(&p, &SVector::from([0.0, 0.0]), &overlay(), 200, 160).unwrap();
        assert_eq!(down.len(), 200 * 160 * 3);
        let right = render_pendulum(&p, &SVector::from([1.0, 0.0]), &overlay(), 200, 160).unwrap();
        let (x0, y0) = rod_centroid(&down, 200);
        let (x1, _) = rod_centroid(&right, 200);
        assert!(
            (x0 - 100.0).abs() < 3.0 && y0 > 64.0,
            "hangs below the pivot: {x0}, {y0}"
        );
        assert!(x1 > x0 + 10.0, "θ > 0 swings right: {x1} vs {x0}");
        assert_ne!(down, right);
    }

    #[test]
    fn cartpole_frame_follows_cart_and_pole() {
        let p = CartPole::default();
        let f = |x: [f64; 4]| render_cartpole(&p, &SVector::from(x), &overlay(), 10.0, 300, 200).unwrap();
        let (cx0, _) = rod_centroid(&f([0.0, 0.0, 0.0, 0.0]), 300);
        let (cx1, _) = rod_centroid(&f([5.0, 0.0, 0.0, 0.0]), 300);
        let (cx2, _) = rod_centroid(&f([0.0, 0.0, 0.5, 0.0]), 300);
        assert!(
            (cx1 - cx0 - 5.0 * 270.0 / 20.0).abs() < 3.0,
            "cart moves with x: {cx0} -> {cx1}"
        );
        assert!(cx2 > cx0 + 5.0, "θ > 0 leans toward +x");
    }

    #[test]
    fn bad_sizes_and_non_finite_states_are_handled() {
        let p = Pendulum::default();
        assert!(render_pendulum(&p, &SVector::zeros(), &overlay(), 0, 100).is_err());
        assert!(render_pendulum(&p, &SVector::zeros(), &overlay(), 100, 10_000).is_err());
        let f = render_pendulum(&p, &SVector::from([f64::NAN, 0.0]), &overlay(), 64, 64).unwrap();
        assert_eq!(f.len(), 64 * 64 * 3);
        assert!(render_cartpole(&CartPole::default(), &SVector::zeros(), &overlay(), 0.0, 64, 64).is_err());
    }
}
