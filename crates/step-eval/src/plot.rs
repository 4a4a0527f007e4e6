//! Line plots of a metric against task completion, one line per method, with ±1
//! standard-error bars: PNG via tiny-skia, text in the renderer's DejaVu font.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

use crate::error::EvalError;

static FONT_BYTES: &[u8] = include_bytes!("../../step-sim/assets/DejaVuSans-Bold.ttf");

/// One line: a name and `(x, mean, error)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend text.
    pub name: String,
    /// Points in x order.
    pub points: Vec<(f64, f64, f64)>,
}

/// A plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// The title (names the model).
    pub title: String,
    /// The y axis label.
    pub y_label: String,
    /// Fixed y range, or None to fit `0..max`.
    pub y_range: Option<(f64, f64)>,
    /// The lines.
    pub series: Vec<Series>,
}

const W: u32 = 640;
const H: u32 = 420;
const LEFT: f32 = 64.0;
const RIGHT: f32 = 150.0;
const TOP: f32 = 56.0;
const BOTTOM: f32 = 52.0;
const COLORS: [(u8, u8, u8); 5] = [
    (214, 96, 77),
    (33, 102, 172),
    (77, 146, 33),
    (118, 42, 131),
    (140, 81, 10),
];

fn paint(rgb: (u8, u8, u8)) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(rgb.0, rgb.1, rgb.2, 255);
    p.anti_alias = true;
    p
}

fn line(pm: &mut Pixmap, pts: &[(f32, f32)], rgb: (u8, u8, u8), width: f32) {
    let mut pb = PathBuilder::new();
    let mut it = pts.iter();
    if let Some(&(x, y)) = it.next() {
        pb.move_to(x, y);
    }
    for &(x, y) in it {
        pb.line_to(x, y);
    }
    if let Some(path) = pb.finish() {
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        pm.stroke_path(&path, &paint(rgb), &stroke, Transform::identity(), None);
    }
}

fn dot(pm: &mut Pixmap, x: f32, y: f32, rgb: (u8, u8, u8)) {
    if let Some(path) = PathBuilder::from_circle(x, y, 3.5) {
        pm.fill_path(
            &path,
            &paint(rgb),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
    }
}

/// Width of `text` at `size` px.
fn text_width(font: &FontRef<'_>, text: &str, size: f32) -> f32 {
    let sf = font.as_scaled(PxScale::from(size));
    text.chars().map(|c| sf.h_advance(sf.glyph_id(c))).sum()
}

/// Draws `text` with its baseline at `y`, starting at `x`, blending onto an opaque pixmap.
fn text(
    pm: &mut Pixmap,
    font: &FontRef<'_>,
    s: &str,
    x: f32,
    y: f32,
    size: f32,
    rgb: (u8, u8, u8),
) {
    let scale = PxScale::from(size);
    let sf = font.as_scaled(scale);
    let mut cx = x;
    let (w, h) = (pm.width(), pm.height());
    let data = pm.data_mut();
    for c in s.chars() {
        let id = sf.glyph_id(c);
        let g = id.with_scale_and_position(scale, point(cx, y));
        cx += sf.h_advance(id);
        let Some(og) = font.outline_glyph(g) else {
            continue;
        };
        let b = og.px_bounds();
        og.draw(|gx, gy, cov| {
            let px = b.min.x as i64 + i64::from(gx);
            let py = b.min.y as i64 + i64::from(gy);
            if px < 0 || py < 0 || px >= i64::from(w) || py >= i64::from(h) {
                return;
            }
            let i = ((py as usize) * (w as usize) + px as usize) * 4;
            let a = cov.clamp(0.0, 1.0);
            if let Some(dst) = data.get_mut(i..i + 3) {
                for (d, s) in dst.iter_mut().zip([rgb.0, rgb.1, rgb.2]) {
                    *d = (f32::from(*d) * (1.0 - a) + f32::from(s) * a).round() as u8;
                }
            }
        });
    }
}

fn nice_step(span: f64) -> f64 {
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let n = raw / mag;
    let m = if n <= 1.0 {
        1.0
    } else if n <= 2.0 {
        2.0
    } else if n <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

/// Renders a plot as PNG bytes.
pub fn render(plot: &Plot) -> Result<Vec<u8>, EvalError> {
    let fail = |message: String| EvalError::Plot {
        file: plot.title.clone(),
        message,
    };
    let font = FontRef::try_from_slice(FONT_BYTES).map_err(|e| fail(format!("font: {e}")))?;
    let mut pm = Pixmap::new(W, H).ok_or_else(|| fail("cannot allocate the image".into()))?;
    pm.fill(Color::WHITE);
    let xs: Vec<f64> = plot
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .collect();
    let (x0, x1) = match (
        xs.iter().copied().reduce(f64::min),
        xs.iter().copied().reduce(f64::max),
    ) {
        (Some(a), Some(b)) => (a - 10.0, b + 10.0),
        _ => (0.0, 100.0),
    };
    let (y0, y1) = plot.y_range.unwrap_or_else(|| {
        let top = plot
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1 + p.2))
            .fold(1.0f64, f64::max);
        (0.0, (top * 1.1).ceil())
    });
    let (pw, ph) = (W as f32 - LEFT - RIGHT, H as f32 - TOP - BOTTOM);
    let sx = |x: f64| LEFT + ((x - x0) / (x1 - x0)) as f32 * pw;
    let sy = |y: f64| TOP + ph - ((y - y0) / (y1 - y0).max(1e-9)) as f32 * ph;
    let grey = (120, 120, 120);
    let light = (225, 225, 225);
    let dark = (30, 30, 30);
    // Grid and y ticks.
    let step = nice_step(y1 - y0);
    let mut t = y0;
    while t <= y1 + 1e-9 {
        let y = sy(t);
        line(&mut pm, &[(LEFT, y), (LEFT + pw, y)], light, 1.0);
        let label = if step < 1.0 {
            format!("{t:.1}")
        } else {
            format!("{t:.0}")
        };
        let tw = text_width(&font, &label, 12.0);
        text(&mut pm, &font, &label, LEFT - 6.0 - tw, y + 4.0, 12.0, grey);
        t += step;
    }
    // x ticks at the completions.
    let mut ticks: Vec<f64> = xs.clone();
    ticks.sort_by(f64::total_cmp);
    ticks.dedup();
    for &x in &ticks {
        let px = sx(x);
        line(&mut pm, &[(px, TOP + ph), (px, TOP + ph + 4.0)], grey, 1.0);
        let label = format!("{x:.0}");
        let tw = text_width(&font, &label, 12.0);
        text(
            &mut pm,
            &font,
            &label,
            px - tw / 2.0,
            TOP + ph + 18.0,
            12.0,
            grey,
        );
    }
    line(
        &mut pm,
        &[(LEFT, TOP), (LEFT, TOP + ph), (LEFT + pw, TOP + ph)],
        dark,
        1.2,
    );
    let xl = "task completion %";
    let tw = text_width(&font, xl, 13.0);
    text(
        &mut pm,
        &font,
        xl,
        LEFT + pw / 2.0 - tw / 2.0,
        H as f32 - 12.0,
        13.0,
        dark,
    );
    text(&mut pm, &font, &plot.y_label, 8.0, TOP - 10.0, 13.0, dark);
    text(&mut pm, &font, &plot.title, 8.0, 20.0, 14.0, dark);
    // Lines, error bars, legend.
    for (i, s) in plot.series.iter().enumerate() {
        let rgb = COLORS[i % COLORS.len()];
        let pts: Vec<(f32, f32)> = s.points.iter().map(|p| (sx(p.0), sy(p.1))).collect();
        line(&mut pm, &pts, rgb, 2.0);
        for &(x, m, e) in &s.points {
            let (px, lo, hi) = (sx(x), sy((m - e).max(y0)), sy((m + e).min(y1)));
            line(&mut pm, &[(px, lo), (px, hi)], rgb, 1.2);
            line(&mut pm, &[(px - 4.0, lo), (px + 4.0, lo)], rgb, 1.2);
            line(&mut pm, &[(px - 4.0, hi), (px + 4.0, hi)], rgb, 1.2);
            dot(&mut pm, px, sy(m), rgb);
        }
        let ly = TOP + 14.0 + 20.0 * i as f32;
        let lx = LEFT + pw + 14.0;
        line(&mut pm, &[(lx, ly - 4.0), (lx + 22.0, ly - 4.0)], rgb, 2.5);
        text(&mut pm, &font, &s.name, lx + 28.0, ly, 12.0, dark);
    }
    step_sim::render::encode_png(&pm).map_err(|e| fail(e.to_string()))
}
