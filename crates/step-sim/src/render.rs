//! # Renderer: the workstation as the fixed camera sees it (SPEC §3.1)
//!
//! A small software rasterizer on `tiny-skia`. The scene is the table (a slab with a
//! visible front edge), the two arms standing at its left and right edges (pedestal,
//! column, beam and gripper; a held block hangs lifted in its gripper) and the five blocks
//! as flat-shaded wooden boxes with dark edges. Each block's number is drawn in
//! DejaVu Sans Bold on every visible face large enough to carry it — always the top face
//! when it is visible and the faces turned to the camera — mapped through the perspective
//! so it lies on the face like a painted label (the paper added numbers to its photos).
//!
//! ## Camera
//!
//! A pinhole camera on the operator's side ([`Camera`]): eye at [`Camera::EYE`] =
//! `(0, -14, 9.5)` in world units (see [`crate::geometry`]: `x` right, `y` away from the
//! camera, `z` up), looking at [`Camera::TARGET`] = `(0, 0.4, 2.2)`, no roll, so world `x`
//! is parallel to the image plane (what `top_face` refers to). The focal length is 0.88 ×
//! the image width at 4:3 (other aspect ratios keep the smaller field), which frames the
//! table, both arms and structures up to about 7 units high.
//!
//! ## Drawing order
//!
//! Every solid is a vertical prism (a footprint rectangle turned by a yaw, between two
//! heights), so any two disjoint solids are split by a plane normal to `z` or to one of
//! their sides. Whichever side of that plane the eye is on is drawn last. Solids whose
//! screen boxes overlap are ordered that way and sorted topologically (painter's
//! algorithm without the failures of sorting faces by depth); within a convex solid the
//! visible faces never overlap. Flat shading from a fixed light above the front left.
//!
//! ## Determinism
//!
//! No clock, no randomness, fixed PNG settings (RGB 8-bit, fast deflate, `Sub` filter):
//! the same input gives the same bytes.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, OutlineCurve};
use step_world::{ArmMode, Arms, BlockId, Side, State};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, PixmapPaint, Rect, Stroke, Transform};

pub use tiny_skia::Pixmap;

use crate::geometry::{GeometryError, Layout, Pose, TABLE, arm_base, canonical_layout, held_pose};

/// The embedded label font (DejaVu Sans Bold, Bitstream Vera licence: `assets/`).
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans-Bold.ttf");

pub(crate) fn font() -> Result<&'static FontRef<'static>, RenderError> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).ok())
        .as_ref()
        .ok_or(RenderError::Font)
}

/// Image size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RenderOptions {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 640,
            height: 480,
        }
    }
}

/// What to draw beyond the geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Style {
    /// Draw the block numbers.
    pub labels: bool,
}

impl Default for Style {
    fn default() -> Self {
        Style { labels: true }
    }
}

/// Why an image could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The state has no layout, or the layout is not physical.
    #[error("cannot lay the state out: {0}")]
    Geometry(#[from] GeometryError),
    /// A zero or too large image size.
    #[error("bad image size {width}x{height} (each side 16..=8192)")]
    BadSize {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
    },
    /// Storyboard states and labels differ in number.
    #[error("storyboard: {states} states but {labels} labels")]
    LabelCount {
        /// Number of states.
        states: usize,
        /// Number of labels.
        labels: usize,
    },
    /// The embedded font did not parse (a build problem).
    #[error("the embedded font does not parse")]
    Font,
    /// PNG encoding failed.
    #[error("PNG encoding: {0}")]
    Png(String),
}

type V3 = [f32; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f32) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

/// The fixed pinhole camera for an image size.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    eye: V3,
    right: V3,
    up: V3,
    forward: V3,
    focal: f32,
    cx: f32,
    cy: f32,
}

impl Camera {
    /// Where the eye is, in world units.
    pub const EYE: [f32; 3] = [0.0, -14.0, 9.5];
    /// The point the camera looks at.
    pub const TARGET: [f32; 3] = [0.0, 0.4, 2.2];

    /// The camera for images of `opts`' size.
    pub fn new(opts: &RenderOptions) -> Camera {
        let (w, h) = (opts.width as f32, opts.height as f32);
        let forward = normalize(sub(Self::TARGET, Self::EYE));
        let right = normalize(cross(forward, [0.0, 0.0, 1.0]));
        let up = cross(right, forward);
        Camera {
            eye: Self::EYE,
            right,
            up,
            forward,
            focal: 0.88 * w.min(h * 4.0 / 3.0),
            cx: w / 2.0,
            cy: h / 2.0,
        }
    }

    /// Pixel coordinates of a world point (`None` behind the camera).
    pub fn project(&self, p: [f32; 3]) -> Option<(f32, f32)> {
        let d = sub(p, self.eye);
        let z = dot(d, self.forward);
        if z <= 0.1 {
            return None;
        }
        Some((
            self.cx + self.focal * dot(d, self.right) / z,
            self.cy - self.focal * dot(d, self.up) / z,
        ))
    }
}

/// A solid: a footprint rectangle (centre, half extents along its yaw and across, yaw)
/// between two heights, with a colour and an optional number label.
#[derive(Clone, Copy, Debug)]
struct Prism {
    cx: f32,
    cy: f32,
    half: [f32; 2],
    yaw: f32,
    z0: f32,
    z1: f32,
    color: [u8; 3],
    label: Option<u8>,
    edges: bool,
}

impl Prism {
    fn from_pose(p: &Pose, color: [u8; 3], label: Option<u8>) -> Prism {
        let [l, w, h] = p.dims();
        Prism {
            cx: p.x,
            cy: p.y,
            half: [l / 2.0, w / 2.0],
            yaw: p.yaw,
            z0: p.z,
            z1: p.z + h,
            color,
            label,
            edges: true,
        }
    }

    fn aabb(c: [f32; 3], size: [f32; 3], color: [u8; 3]) -> Prism {
        Prism {
            cx: c[0],
            cy: c[1],
            half: [size[0] / 2.0, size[1] / 2.0],
            yaw: 0.0,
            z0: c[2],
            z1: c[2] + size[2],
            color,
            label: None,
            edges: true,
        }
    }

    fn axes(&self) -> ([f32; 2], [f32; 2]) {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        ([c, s], [-s, c])
    }

    /// Footprint corners, counter-clockwise from above.
    fn corners(&self) -> [[f32; 2]; 4] {
        let (a, b) = self.axes();
        let [hx, hy] = self.half;
        let at = |u: f32, v: f32| [self.cx + u * a[0] + v * b[0], self.cy + u * a[1] + v * b[1]];
        [at(-hx, -hy), at(hx, -hy), at(hx, hy), at(-hx, hy)]
    }

    fn centre(&self) -> V3 {
        [self.cx, self.cy, (self.z0 + self.z1) / 2.0]
    }

    /// The faces as (corners, outward normal), top first, bottom last.
    fn faces(&self) -> Vec<([V3; 4], V3)> {
        let c = self.corners();
        let lo = |i: usize| [c[i][0], c[i][1], self.z0];
        let hi = |i: usize| [c[i][0], c[i][1], self.z1];
        let mut out = vec![([hi(0), hi(1), hi(2), hi(3)], [0.0, 0.0, 1.0])];
        for i in 0..4 {
            let j = (i + 1) % 4;
            let e = [c[j][0] - c[i][0], c[j][1] - c[i][1]];
            let n = normalize([e[1], -e[0], 0.0]);
            out.push(([lo(i), lo(j), hi(j), hi(i)], n));
        }
        out.push(([lo(3), lo(2), lo(1), lo(0)], [0.0, 0.0, -1.0]));
        out
    }
}

/// Projection interval of a prism on a horizontal axis `n`.
fn interval(p: &Prism, n: [f32; 2]) -> (f32, f32) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for c in p.corners() {
        let d = c[0] * n[0] + c[1] * n[1];
        lo = lo.min(d);
        hi = hi.max(d);
    }
    (lo, hi)
}

/// Must `a` be drawn before `b`? From the plane that separates them best: the solid on the
/// eye's side of it is in front. `None` when they interpenetrate.
fn behind(a: &Prism, b: &Prism, eye: V3) -> Option<bool> {
    let mut best: Option<(f32, bool)> = None;
    let mut consider = |gap: f32, a_low: bool, plane: f32, eye_d: f32| {
        // a_low: a lies on the low side of the plane.
        let eye_high = eye_d > plane;
        let a_first = a_low == eye_high;
        if best.is_none_or(|(g, _)| gap > g) {
            best = Some((gap, a_first));
        }
    };
    // Vertical separation.
    if a.z1 <= b.z0 + 1e-3 {
        consider(b.z0 - a.z1, true, (a.z1 + b.z0) / 2.0, eye[2]);
    } else if b.z1 <= a.z0 + 1e-3 {
        consider(a.z0 - b.z1, false, (b.z1 + a.z0) / 2.0, eye[2]);
    }
    let (a1, a2) = a.axes();
    let (b1, b2) = b.axes();
    for n in [a1, a2, b1, b2] {
        let (alo, ahi) = interval(a, n);
        let (blo, bhi) = interval(b, n);
        let e = eye[0] * n[0] + eye[1] * n[1];
        if ahi <= blo + 1e-3 {
            consider(blo - ahi, true, (ahi + blo) / 2.0, e);
        } else if bhi <= alo + 1e-3 {
            consider(alo - bhi, false, (bhi + alo) / 2.0, e);
        }
    }
    best.map(|(_, a_first)| a_first)
}

/// Screen bounding box of a prism.
fn screen_box(p: &Prism, cam: &Camera) -> Option<[f32; 4]> {
    let mut bb = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    for c in p.corners() {
        for z in [p.z0, p.z1] {
            let (x, y) = cam.project([c[0], c[1], z])?;
            bb = [bb[0].min(x), bb[1].min(y), bb[2].max(x), bb[3].max(y)];
        }
    }
    Some(bb)
}

/// Painter's order: topological sort of "behind" among solids whose screen boxes
/// overlap; ties (and cycles, which disjoint prisms should not produce) by distance.
fn draw_order(prisms: &[Prism], cam: &Camera) -> Vec<usize> {
    let n = prisms.len();
    let boxes: Vec<Option<[f32; 4]>> = prisms.iter().map(|p| screen_box(p, cam)).collect();
    let dist: Vec<f32> = prisms
        .iter()
        .map(|p| {
            let d = sub(p.centre(), cam.eye);
            dot(d, d)
        })
        .collect();
    // before[i][j]: i must be drawn before j.
    let mut indegree = vec![0usize; n];
    let mut after: Vec<Vec<usize>> = vec![Vec::new(); n];
    for i in 0..n {
        for j in i + 1..n {
            let overlap = match (boxes[i], boxes[j]) {
                (Some(a), Some(b)) => a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3],
                _ => false,
            };
            if !overlap {
                continue;
            }
            let (first, second) = match behind(&prisms[i], &prisms[j], cam.eye) {
                Some(true) => (i, j),
                Some(false) => (j, i),
                None if dist[i] >= dist[j] => (i, j),
                None => (j, i),
            };
            after[first].push(second);
            indegree[second] += 1;
        }
    }
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        // The farthest ready solid; if none is ready (a cycle), the farthest left.
        let pick = |ready_only: bool| {
            (0..n)
                .filter(|&i| !done[i] && (!ready_only || indegree[i] == 0))
                .max_by(|&a, &b| dist[a].total_cmp(&dist[b]).then(b.cmp(&a)))
        };
        let Some(i) = pick(true).or_else(|| pick(false)) else {
            break;
        };
        done[i] = true;
        order.push(i);
        for &j in &after[i] {
            indegree[j] = indegree[j].saturating_sub(1);
        }
    }
    order
}

/// Direction *towards* the light.
const LIGHT: V3 = [-0.4, -0.6, 1.0];

fn shade(color: [u8; 3], n: V3) -> Color {
    let l = normalize(LIGHT);
    let k = 0.55 + 0.45 * dot(n, l).max(0.0);
    let c = |v: u8| ((f32::from(v) * k).round().clamp(0.0, 255.0)) as u8;
    Color::from_rgba8(c(color[0]), c(color[1]), c(color[2]), 255)
}

pub(crate) fn paint(color: Color) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(color);
    p.anti_alias = true;
    p
}

const WOOD: [u8; 3] = [226, 180, 120];
const EDGE: [u8; 4] = [50, 32, 16, 255];
const INK: [u8; 4] = [25, 20, 15, 255];
const TABLE_TOP: [u8; 3] = [150, 158, 150];
const ARM: [u8; 3] = [232, 120, 40];
const ARM_DARK: [u8; 3] = [90, 92, 98];
const BACKGROUND: [u8; 3] = [222, 226, 232];

/// One glyph's outline as (contours of points), in font units, y up, flattened.
fn glyph_contours(ch: char) -> Result<Vec<Vec<[f32; 2]>>, RenderError> {
    let f = font()?;
    let Some(outline) = f.outline(f.glyph_id(ch)) else {
        return Ok(Vec::new());
    };
    let mut contours: Vec<Vec<[f32; 2]>> = Vec::new();
    let mut last: Option<[f32; 2]> = None;
    let mut push = |contours: &mut Vec<Vec<[f32; 2]>>, start: [f32; 2], pts: &[[f32; 2]]| {
        let new = match last {
            Some(l) => (l[0] - start[0]).abs() > 1e-3 || (l[1] - start[1]).abs() > 1e-3,
            None => true,
        };
        if new {
            contours.push(vec![start]);
        }
        if let Some(c) = contours.last_mut() {
            c.extend_from_slice(pts);
        }
        last = pts.last().copied();
    };
    const STEPS: usize = 6;
    for curve in &outline.curves {
        match curve {
            OutlineCurve::Line(a, b) => push(&mut contours, [a.x, a.y], &[[b.x, b.y]]),
            OutlineCurve::Quad(a, b, c) => {
                let pts: Vec<[f32; 2]> = (1..=STEPS)
                    .map(|k| {
                        let t = k as f32 / STEPS as f32;
                        let u = 1.0 - t;
                        [
                            u * u * a.x + 2.0 * u * t * b.x + t * t * c.x,
                            u * u * a.y + 2.0 * u * t * b.y + t * t * c.y,
                        ]
                    })
                    .collect();
                push(&mut contours, [a.x, a.y], &pts);
            }
            OutlineCurve::Cubic(a, b, c, d) => {
                let pts: Vec<[f32; 2]> = (1..=STEPS)
                    .map(|k| {
                        let t = k as f32 / STEPS as f32;
                        let u = 1.0 - t;
                        let (w0, w1, w2, w3) =
                            (u * u * u, 3.0 * u * u * t, 3.0 * u * t * t, t * t * t);
                        [
                            w0 * a.x + w1 * b.x + w2 * c.x + w3 * d.x,
                            w0 * a.y + w1 * b.y + w2 * c.y + w3 * d.y,
                        ]
                    })
                    .collect();
                push(&mut contours, [a.x, a.y], &pts);
            }
        }
    }
    Ok(contours)
}

/// A text string's glyph contours laid out along x (font units), and its bounding box.
pub(crate) struct Text {
    contours: Vec<Vec<[f32; 2]>>,
    pub(crate) bbox: [f32; 4],
}

pub(crate) fn layout_text(s: &str) -> Result<Text, RenderError> {
    let f = font()?;
    let mut x = 0.0;
    let mut contours = Vec::new();
    for ch in s.chars() {
        for c in glyph_contours(ch)? {
            contours.push(
                c.into_iter()
                    .map(|[px, py]| [px + x, py])
                    .collect::<Vec<_>>(),
            );
        }
        x += f.h_advance_unscaled(f.glyph_id(ch));
    }
    let mut bbox = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    for p in contours.iter().flatten() {
        bbox = [
            bbox[0].min(p[0]),
            bbox[1].min(p[1]),
            bbox[2].max(p[0]),
            bbox[3].max(p[1]),
        ];
    }
    if contours.is_empty() {
        bbox = [0.0, 0.0, 1.0, 1.0];
    }
    Ok(Text { contours, bbox })
}

/// The ten digits, laid out once.
fn digits() -> Result<&'static [Text], RenderError> {
    static DIGITS: OnceLock<Option<Vec<Text>>> = OnceLock::new();
    DIGITS
        .get_or_init(|| {
            (0..=9u8)
                .map(|d| layout_text(&d.to_string()).ok())
                .collect::<Option<Vec<Text>>>()
        })
        .as_deref()
        .ok_or(RenderError::Font)
}

/// Fill text whose font-unit points are mapped to pixels by `map`.
pub(crate) fn fill_text(
    pixmap: &mut Pixmap,
    text: &Text,
    color: Color,
    map: impl Fn([f32; 2]) -> Option<(f32, f32)>,
) {
    let mut pb = PathBuilder::new();
    for contour in &text.contours {
        let mut first = true;
        for &p in contour {
            let Some((x, y)) = map(p) else { return };
            if first {
                pb.move_to(x, y);
                first = false;
            } else {
                pb.line_to(x, y);
            }
        }
        pb.close();
    }
    if let Some(path) = pb.finish() {
        pixmap.fill_path(
            &path,
            &paint(color),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
    }
}

fn polygon(pts: &[(f32, f32)]) -> Option<tiny_skia::Path> {
    let mut pb = PathBuilder::new();
    let (first, rest) = pts.split_first()?;
    pb.move_to(first.0, first.1);
    for p in rest {
        pb.line_to(p.0, p.1);
    }
    pb.close();
    pb.finish()
}

/// Draw one solid: its visible faces, edges and labels.
fn draw_prism(
    pixmap: &mut Pixmap,
    cam: &Camera,
    p: &Prism,
    style: &Style,
    labels: &[Text],
    line: f32,
    cover: &[Vec<(f32, f32)>],
) {
    let edge = Color::from_rgba8(EDGE[0], EDGE[1], EDGE[2], EDGE[3]);
    for (corners, n) in p.faces() {
        let centre = scale(corners.iter().fold([0.0; 3], |acc, c| add(acc, *c)), 0.25);
        let to_eye = sub(cam.eye, centre);
        if dot(n, to_eye) <= 1e-4 {
            continue;
        }
        let Some(pts) = corners
            .iter()
            .map(|c| cam.project(*c))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let Some(path) = polygon(&pts) else { continue };
        pixmap.fill_path(
            &path,
            &paint(shade(p.color, n)),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
        if p.edges {
            let stroke = Stroke {
                width: line,
                ..Stroke::default()
            };
            pixmap.stroke_path(&path, &paint(edge), &stroke, Transform::identity(), None);
        }
        if let (true, Some(text)) = (
            style.labels,
            p.label.and_then(|n| labels.get(usize::from(n))),
        ) {
            draw_label(pixmap, cam, &corners, n, centre, text, cover);
        }
    }
}

/// Paint a label on a face, upright as the camera sees it, as large as the face allows.
#[allow(clippy::too_many_arguments)]
fn draw_label(
    pixmap: &mut Pixmap,
    cam: &Camera,
    corners: &[V3; 4],
    n: V3,
    centre: V3,
    text: &Text,
    cover: &[Vec<(f32, f32)>],
) {
    // In-plane axes: `right` runs left to right on screen, `up` bottom to top.
    let e1 = sub(corners[1], corners[0]);
    let e2 = sub(corners[3], corners[0]);
    let (l1, l2) = (dot(e1, e1).sqrt(), dot(e2, e2).sqrt());
    if l1 <= 0.0 || l2 <= 0.0 {
        return;
    }
    let (u1, u2) = (scale(e1, 1.0 / l1), scale(e2, 1.0 / l2));
    let (mut right, rl, mut up, ul) = if n[2].abs() > 0.5 {
        // A top face: right is the axis closer to x, up points away from the camera.
        if u1[0].abs() >= u2[0].abs() {
            (u1, l1, u2, l2)
        } else {
            (u2, l2, u1, l1)
        }
    } else {
        // A side face: up is z.
        if u1[2].abs() > u2[2].abs() {
            (u2, l2, u1, l1)
        } else {
            (u1, l1, u2, l2)
        }
    };
    if n[2].abs() > 0.5 {
        if right[0] < 0.0 {
            right = scale(right, -1.0);
        }
        if up[1] < 0.0 {
            up = scale(up, -1.0);
        }
    } else {
        right = normalize(cross([0.0, 0.0, 1.0], n));
        up = [0.0, 0.0, 1.0];
    }
    let (tw, th) = (text.bbox[2] - text.bbox[0], text.bbox[3] - text.bbox[1]);
    let width = (0.72 * rl).min(0.72 * ul * tw / th).min(0.95 * tw / th);
    let s = width / tw;
    // Screen pixels per world unit along each axis at the centre.
    let px_per = |axis: V3| {
        let (Some(a), Some(b)) = (
            cam.project(add(centre, scale(axis, -0.05))),
            cam.project(add(centre, scale(axis, 0.05))),
        ) else {
            return 0.0;
        };
        ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() / 0.1
    };
    let (pr, pu) = (px_per(right), px_per(up));
    if pr <= 0.0 || pu <= 0.0 {
        return;
    }
    // A face seen at a grazing angle gets a label stretched along its foreshortened axis
    // (up to 2.2×, within the face), so the number keeps its shape on screen.
    let stretch = (pr / pu).clamp(1.0, 2.2).min(0.8 * ul / (s * th)).max(1.0);
    let height = s * th * stretch;
    // Skip labels too small to read.
    if height * pu < 6.0 || width * pr < 3.0 {
        return;
    }
    // Slide the label along the face, away from solids drawn later that would hide it.
    let slack_r = ((rl - 1.15 * width) / 2.0).max(0.0);
    let slack_u = ((ul - 1.15 * height) / 2.0).max(0.0);
    let hidden = |c: V3| {
        [
            (-0.55, -0.55),
            (0.55, -0.55),
            (0.55, 0.55),
            (-0.55, 0.55),
            (0.0, 0.0),
            (0.0, -0.55),
            (0.0, 0.55),
            (-0.55, 0.0),
            (0.55, 0.0),
        ]
        .iter()
        .any(|&(a, b)| {
            let w = add(c, add(scale(right, a * width), scale(up, b * height)));
            cam.project(w)
                .is_some_and(|q| cover.iter().any(|hull| inside_convex(hull, q)))
        })
    };
    let offsets = [
        (0.0, 0.0),
        (-0.5, 0.0),
        (0.5, 0.0),
        (0.0, -0.5),
        (0.0, 0.5),
        (-1.0, 0.0),
        (1.0, 0.0),
        (0.0, -1.0),
        (0.0, 1.0),
        (-1.0, -1.0),
        (1.0, -1.0),
        (-1.0, 1.0),
        (1.0, 1.0),
    ];
    let at = offsets
        .iter()
        .map(|&(a, b)| {
            add(
                centre,
                add(scale(right, a * slack_r), scale(up, b * slack_u)),
            )
        })
        .find(|&c| !hidden(c));
    // Hidden (at least in part) wherever it goes: leave it to the block's other faces.
    let Some(at) = at else { return };
    let (gx, gy) = (
        (text.bbox[0] + text.bbox[2]) / 2.0,
        (text.bbox[1] + text.bbox[3]) / 2.0,
    );
    let lift = scale(n, 0.002);
    let ink = Color::from_rgba8(INK[0], INK[1], INK[2], INK[3]);
    fill_text(pixmap, text, ink, |[x, y]| {
        let w = add(
            add(at, lift),
            add(
                scale(right, (x - gx) * s),
                scale(up, (y - gy) * s * stretch),
            ),
        );
        cam.project(w)
    });
}

/// The convex hull of a solid's projected corners (counter-clockwise on screen).
fn screen_hull(p: &Prism, cam: &Camera) -> Vec<(f32, f32)> {
    let mut pts: Vec<(f32, f32)> = p
        .corners()
        .iter()
        .flat_map(|c| [[c[0], c[1], p.z0], [c[0], c[1], p.z1]])
        .filter_map(|w| cam.project(w))
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let turn = |o: (f32, f32), a: (f32, f32), b: (f32, f32)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f32, f32)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f32, f32)>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && turn(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Is `q` strictly inside a convex polygon (either winding)?
fn inside_convex(hull: &[(f32, f32)], q: (f32, f32)) -> bool {
    if hull.len() < 3 {
        return false;
    }
    let mut sign = 0.0f32;
    for (i, &a) in hull.iter().enumerate() {
        let b = hull[(i + 1) % hull.len()];
        let c = (b.0 - a.0) * (q.1 - a.1) - (b.1 - a.1) * (q.0 - a.0);
        if c.abs() < 1e-6 {
            return false;
        }
        if sign == 0.0 {
            sign = c.signum();
        } else if c.signum() != sign {
            return false;
        }
    }
    true
}

/// The solids of a scene: arms first, then blocks.
fn scene(layout: &Layout, arms: Arms) -> Vec<Prism> {
    let mut out = Vec::new();
    for side in Side::BOTH {
        let (bx, by) = arm_base(side);
        let sign = if bx < 0.0 { -1.0 } else { 1.0 };
        let col_x = bx + sign * 0.75;
        out.push(Prism::aabb([col_x, by, -0.6], [1.4, 1.6, 1.6], ARM_DARK));
        // The gripper is at the block it holds or has just released (until `Withdraw`),
        // else at rest near its edge.
        let at = match arms.get(side) {
            ArmMode::Holding(b) | ArmMode::Released(b) => Some(*layout.pose(b)),
            ArmMode::Free => None,
        };
        let grip = at.unwrap_or_else(|| {
            let mut p = held_pose(side);
            p.x = bx - sign * 1.6;
            p
        });
        // Grip off-centre, towards the arm, so the block's labels stay visible.
        let (ax, ay) = grip.axis();
        let (wx, wy) = (-ay, ax);
        let [len, across, _] = grip.dims();
        let toward = if (col_x - grip.x) * ax + (by - grip.y) * ay >= 0.0 {
            1.0
        } else {
            -1.0
        };
        let off = (len / 2.0 - 0.55).clamp(0.0, 0.95) * toward;
        let (gx, gy) = (grip.x + ax * off, grip.y + ay * off);
        // The beam stays high (over whatever stands between), a rod drops to the gripper.
        let top = (grip.top() + 0.9).max(5.0);
        out.push(Prism::aabb(
            [col_x, by, 1.0],
            [0.7, 0.7, top + 0.45 - 1.0],
            ARM,
        ));
        // The beam runs along x from the column, then along y to the gripper.
        out.push(Prism::aabb(
            [(gx + col_x) / 2.0, by, top],
            [(gx - col_x).abs() + 0.5, 0.5, 0.45],
            ARM,
        ));
        if (gy - by).abs() > 0.05 {
            out.push(Prism::aabb(
                [gx, (gy + by) / 2.0, top],
                [0.5, (gy - by).abs() + 0.5, 0.45],
                ARM,
            ));
        }
        out.push(Prism::aabb(
            [gx, gy, grip.top() + 0.3],
            [0.3, 0.3, top - grip.top() - 0.3],
            ARM_DARK,
        ));
        let spread = across / 2.0 + 0.12;
        let turned = |cx: f32, cy: f32, half: [f32; 2], z0: f32, z1: f32| Prism {
            cx,
            cy,
            half,
            yaw: grip.yaw,
            z0,
            z1,
            color: ARM_DARK,
            label: None,
            edges: true,
        };
        out.push(turned(
            gx,
            gy,
            [0.15, spread + 0.075],
            grip.top() + 0.05,
            grip.top() + 0.3,
        ));
        let finger_low = (grip.z - 0.1).max(grip.top() - 0.7);
        for s in [-1.0, 1.0] {
            out.push(turned(
                gx + wx * s * spread,
                gy + wy * s * spread,
                [0.15, 0.075],
                finger_low,
                grip.top() + 0.05,
            ));
        }
    }
    for b in BlockId::ALL {
        out.push(Prism::from_pose(layout.pose(b), WOOD, Some(b.number())));
    }
    out
}

pub(crate) fn check_size(opts: &RenderOptions) -> Result<(), RenderError> {
    let ok = |v: u32| (16..=8192).contains(&v);
    if ok(opts.width) && ok(opts.height) {
        Ok(())
    } else {
        Err(RenderError::BadSize {
            width: opts.width,
            height: opts.height,
        })
    }
}

/// Render a layout into a pixmap (opaque RGBA), with a drawing style.
pub fn render_rgba_styled(
    layout: &Layout,
    arms: Arms,
    opts: &RenderOptions,
    style: &Style,
) -> Result<Pixmap, RenderError> {
    check_size(opts)?;
    let mut pixmap = Pixmap::new(opts.width, opts.height).ok_or(RenderError::BadSize {
        width: opts.width,
        height: opts.height,
    })?;
    pixmap.fill(Color::from_rgba8(
        BACKGROUND[0],
        BACKGROUND[1],
        BACKGROUND[2],
        255,
    ));
    let cam = Camera::new(opts);
    let line = (opts.width as f32 / 640.0).max(0.6);
    // The table: a slab under everything else.
    let mut table = Prism::aabb(
        [0.0, 0.0, -0.45],
        [TABLE.width, TABLE.depth, 0.45],
        TABLE_TOP,
    );
    table.edges = true;
    draw_prism(&mut pixmap, &cam, &table, style, &[], line, &[]);
    let labels = digits()?;
    let prisms = scene(layout, arms);
    let order: Vec<&Prism> = draw_order(&prisms, &cam)
        .into_iter()
        .filter_map(|i| prisms.get(i))
        .collect();
    let hulls: Vec<Vec<(f32, f32)>> = order.iter().map(|p| screen_hull(p, &cam)).collect();
    for (k, p) in order.iter().enumerate() {
        let later = hulls.get(k + 1..).unwrap_or(&[]);
        draw_prism(&mut pixmap, &cam, p, style, labels, line, later);
    }
    Ok(pixmap)
}

/// Render a layout into a pixmap (opaque RGBA), numbers drawn.
pub fn render_rgba(
    layout: &Layout,
    arms: Arms,
    opts: &RenderOptions,
) -> Result<Pixmap, RenderError> {
    render_rgba_styled(layout, arms, opts, &Style::default())
}

/// Encode an opaque pixmap as an RGB PNG with fixed settings.
pub fn encode_png(pixmap: &Pixmap) -> Result<Vec<u8>, RenderError> {
    let rgb: Vec<u8> = pixmap
        .data()
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, pixmap.width(), pixmap.height());
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        enc.set_filter(png::Filter::Sub);
        let mut w = enc
            .write_header()
            .map_err(|e| RenderError::Png(e.to_string()))?;
        w.write_image_data(&rgb)
            .map_err(|e| RenderError::Png(e.to_string()))?;
        w.finish().map_err(|e| RenderError::Png(e.to_string()))?;
    }
    Ok(out)
}

/// Render a layout as a PNG.
pub fn render_png(
    layout: &Layout,
    arms: Arms,
    opts: &RenderOptions,
) -> Result<Vec<u8>, RenderError> {
    encode_png(&render_rgba(layout, arms, opts)?)
}

/// Render an abstract state (laid out by [`canonical_layout`]) as a PNG.
pub fn render_state_png(state: &State, opts: &RenderOptions) -> Result<Vec<u8>, RenderError> {
    let layout = canonical_layout(state)?;
    render_png(&layout, state.arms, opts)
}

/// Pixels of grey between two panels of a storyboard.
pub const STORYBOARD_GAP: u32 = 12;

/// States side by side, each `opts`-sized with its caption underneath, separated by a
/// grey band of [`STORYBOARD_GAP`] pixels, as one PNG. The caption band is at least 28
/// pixels high, so a caption's capitals are about 14 pixels tall at the image's natural
/// size.
pub fn storyboard_png(
    states: &[State],
    labels: &[String],
    opts: &RenderOptions,
) -> Result<Vec<u8>, RenderError> {
    if states.len() != labels.len() {
        return Err(RenderError::LabelCount {
            states: states.len(),
            labels: labels.len(),
        });
    }
    check_size(opts)?;
    let mut panels = Vec::with_capacity(states.len());
    for state in states {
        let layout = canonical_layout(state)?;
        panels.push(render_rgba(&layout, state.arms, opts)?);
    }
    storyboard_of(&panels, labels, opts)
}

/// Panels side by side, each `opts`-sized (as a renderer drew it) with its caption
/// underneath, as [`storyboard_png`] lays them out: the storyboard of any scenario's
/// renderer.
pub fn storyboard_of(
    panels: &[Pixmap],
    labels: &[String],
    opts: &RenderOptions,
) -> Result<Vec<u8>, RenderError> {
    if panels.len() != labels.len() {
        return Err(RenderError::LabelCount {
            states: panels.len(),
            labels: labels.len(),
        });
    }
    check_size(opts)?;
    let caption_h = (opts.height / 8).max(28);
    let n = u32::try_from(panels.len().max(1)).unwrap_or(1);
    let pitch = opts.width.saturating_add(STORYBOARD_GAP);
    let (w, h) = (
        pitch.saturating_mul(n).saturating_sub(STORYBOARD_GAP),
        opts.height + caption_h,
    );
    // A storyboard may be wider than one image, within reason.
    if w > 32_768 || h > 8192 {
        return Err(RenderError::BadSize {
            width: w,
            height: h,
        });
    }
    let mut board = Pixmap::new(w, h).ok_or(RenderError::BadSize {
        width: w,
        height: h,
    })?;
    board.fill(Color::WHITE);
    let mut grey = Paint::default();
    grey.set_color_rgba8(190, 190, 190, 255);
    for k in 1..n {
        let x = (pitch * k - STORYBOARD_GAP) as f32;
        if let Some(r) = Rect::from_xywh(x, 0.0, STORYBOARD_GAP as f32, h as f32) {
            board.fill_rect(r, &grey, Transform::identity(), None);
        }
    }
    let ink = Color::from_rgba8(INK[0], INK[1], INK[2], INK[3]);
    for (k, (panel, label)) in panels.iter().zip(labels).enumerate() {
        let x0 = pitch as f32 * k as f32;
        board.draw_pixmap(
            x0 as i32,
            0,
            panel.as_ref(),
            &PixmapPaint::default(),
            Transform::identity(),
            None,
        );
        let text = layout_text(label)?;
        // One scale for every caption: cap height about half the caption band.
        let f = font()?;
        let tw = text.bbox[2] - text.bbox[0];
        let px = (caption_h as f32 * 0.5 / f.ascent_unscaled().max(1.0))
            .min(opts.width as f32 * 0.95 / tw.max(1.0));
        let cx = x0 + opts.width as f32 / 2.0;
        let baseline = opts.height as f32 + caption_h as f32 * 0.72;
        let gx = (text.bbox[0] + text.bbox[2]) / 2.0;
        fill_text(&mut board, &text, ink, |[x, y]| {
            Some((cx + (x - gx) * px, baseline - y * px))
        });
    }
    encode_png(&board)
}
