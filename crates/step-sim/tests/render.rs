//! The renderer: determinism, PNG form, a committed reference image, visible numbers.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use step_sim::geometry::{Layout, canonical_layout, random_start, to_abstract};
use step_sim::render::{
    Camera, RenderError, RenderOptions, Style, render_png, render_rgba, render_rgba_styled,
    render_state_png, storyboard_png,
};
use step_world::{Arms, State, StepAction, TaskSet, outcomes};

fn goal(name: &str) -> State {
    TaskSet::builtin().unwrap().get(name).unwrap().goal
}

fn start_layout(seed: u64) -> Layout {
    random_start(&mut ChaCha8Rng::seed_from_u64(seed))
}

/// Decode a PNG into (width, height, RGB bytes).
fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn same_input_same_bytes() {
    let opts = RenderOptions::default();
    let s = goal("Arch");
    assert_eq!(
        render_state_png(&s, &opts).unwrap(),
        render_state_png(&s, &opts).unwrap()
    );
    let l = start_layout(5);
    assert_eq!(
        render_png(&l, Arms::default(), &opts).unwrap(),
        render_png(&l, Arms::default(), &opts).unwrap()
    );
}

#[test]
fn png_decodes_at_the_requested_size() {
    let s = goal("Bridge");
    let (w, h, rgb) = decode(&render_state_png(&s, &RenderOptions::default()).unwrap());
    assert_eq!((w, h, rgb.len()), (640, 480, 640 * 480 * 3));
    let opts = RenderOptions {
        width: 320,
        height: 200,
    };
    let (w, h, _) = decode(&render_state_png(&s, &opts).unwrap());
    assert_eq!((w, h), (320, 200));
    let bad = RenderOptions {
        width: 0,
        height: 480,
    };
    assert!(matches!(
        render_state_png(&s, &bad),
        Err(RenderError::BadSize { .. })
    ));
}

#[test]
fn different_states_give_different_images() {
    let opts = RenderOptions {
        width: 320,
        height: 240,
    };
    let tasks = TaskSet::builtin().unwrap();
    let mut images: Vec<Vec<u8>> = tasks
        .tasks
        .iter()
        .map(|t| decode(&render_state_png(&t.goal, &opts).unwrap()).2)
        .collect();
    images.push(decode(&render_png(&start_layout(1), Arms::default(), &opts).unwrap()).2);
    for i in 0..images.len() {
        for j in i + 1..images.len() {
            let differing = images[i]
                .chunks(3)
                .zip(images[j].chunks(3))
                .filter(|(a, b)| a != b)
                .count();
            assert!(
                differing > 500,
                "images {i} and {j} differ in only {differing} pixels"
            );
        }
    }
}

/// Pixels (x, y) inside the convex polygon `poly` (screen coordinates).
fn pixels_inside(poly: &[(f32, f32)], w: u32, h: u32) -> Vec<(u32, u32)> {
    let inside = |q: (f32, f32)| {
        let mut sign = 0.0f32;
        for (i, &a) in poly.iter().enumerate() {
            let b = poly[(i + 1) % poly.len()];
            let c = (b.0 - a.0) * (q.1 - a.1) - (b.1 - a.1) * (q.0 - a.0);
            if sign == 0.0 {
                sign = c.signum();
            } else if c.signum() != sign {
                return false;
            }
        }
        true
    };
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if inside((x as f32 + 0.5, y as f32 + 0.5)) {
                out.push((x, y));
            }
        }
    }
    out
}

/// How many pixels inside `poly` differ between two renderings.
fn differing_inside(a: &tiny_skia::Pixmap, b: &tiny_skia::Pixmap, poly: &[(f32, f32)]) -> usize {
    pixels_inside(poly, a.width(), a.height())
        .into_iter()
        .filter(|&(x, y)| a.pixel(x, y) != b.pixel(x, y))
        .count()
}

#[test]
fn every_block_number_is_drawn_on_its_top_face() {
    let opts = RenderOptions::default();
    let cam = Camera::new(&opts);
    for seed in [1u64, 2, 3] {
        let l = start_layout(seed);
        let with = render_rgba(&l, Arms::default(), &opts).unwrap();
        let without =
            render_rgba_styled(&l, Arms::default(), &opts, &Style { labels: false }).unwrap();
        for (i, p) in l.poses.iter().enumerate() {
            let top: Vec<(f32, f32)> = p
                .corners()
                .iter()
                .map(|&(x, y)| cam.project([x, y, p.top()]).unwrap())
                .collect();
            let n = differing_inside(&with, &without, &top);
            assert!(
                n >= 15,
                "seed {seed}: block {} top face shows {n} label pixels",
                i + 1
            );
        }
    }
}

#[test]
fn stacked_blocks_show_their_numbers_on_the_camera_side() {
    // Stacking covers every top face but the last: the numbers must be on the front faces.
    let s = goal("Stacking");
    let opts = RenderOptions::default();
    let cam = Camera::new(&opts);
    let l = canonical_layout(&s).unwrap();
    let with = render_rgba(&l, s.arms, &opts).unwrap();
    let without = render_rgba_styled(&l, s.arms, &opts, &Style { labels: false }).unwrap();
    for (i, p) in l.poses.iter().enumerate() {
        // The face of the footprint edge nearest the camera (smallest y).
        let c = p.corners();
        let k = (0..4)
            .min_by(|&a, &b| {
                let ya = c[a].1 + c[(a + 1) % 4].1;
                let yb = c[b].1 + c[(b + 1) % 4].1;
                ya.total_cmp(&yb)
            })
            .unwrap();
        let (a, b) = (c[k], c[(k + 1) % 4]);
        let face: Vec<(f32, f32)> = [
            [a.0, a.1, p.z],
            [b.0, b.1, p.z],
            [b.0, b.1, p.top()],
            [a.0, a.1, p.top()],
        ]
        .iter()
        .map(|&w| cam.project(w).unwrap())
        .collect();
        let n = differing_inside(&with, &without, &face);
        assert!(n >= 15, "block {} front face shows {n} label pixels", i + 1);
    }
}

#[test]
fn a_held_block_is_drawn_lifted_at_its_arm() {
    let opts = RenderOptions::default();
    let l = start_layout(4);
    let s = to_abstract(&l, Arms::default()).unwrap();
    let step: StepAction = "Left: Pick block 2 | Right: Idle".parse().unwrap();
    let (_, held) = outcomes(&s, &step)[0];
    let hl = canonical_layout(&held).unwrap();
    let p = hl.poses[1];
    assert!(p.z > 3.0 && p.x < -3.0, "{p:?}");
    let with = render_rgba(&hl, held.arms, &opts).unwrap();
    let without = render_rgba_styled(&hl, held.arms, &opts, &Style { labels: false }).unwrap();
    let cam = Camera::new(&opts);
    let top: Vec<(f32, f32)> = p
        .corners()
        .iter()
        .map(|&(x, y)| cam.project([x, y, p.top()]).unwrap())
        .collect();
    assert!(differing_inside(&with, &without, &top) >= 15);
}

#[test]
fn an_arm_that_has_not_withdrawn_is_drawn_at_its_block() {
    let opts = RenderOptions::default();
    let l = start_layout(4);
    let s = to_abstract(&l, Arms::default()).unwrap();
    let pick: StepAction = "Left: Idle | Right: Pick block 3".parse().unwrap();
    let held = outcomes(&s, &pick)[0].1;
    let place: StepAction = "Left: Idle | Right: Stand block 3".parse().unwrap();
    let released = outcomes(&held, &place)[0].1;
    assert_eq!(
        released.arms.right,
        step_world::ArmMode::Released(step_world::BlockId::new(3).unwrap())
    );
    let lr = canonical_layout(&released).unwrap();
    let at_block = render_rgba(&lr, released.arms, &opts).unwrap();
    let withdrawn = render_rgba(&lr, Arms::default(), &opts).unwrap();
    // Above the released block's top, the gripper is drawn only while the arm is there.
    let cam = Camera::new(&opts);
    let p = lr.poses[2];
    let (x, y) = cam.project([p.x, p.y, p.top() + 0.6]).unwrap();
    let near: Vec<(f32, f32)> = [(-6.0, -6.0), (6.0, -6.0), (6.0, 6.0), (-6.0, 6.0)]
        .iter()
        .map(|&(dx, dy)| (x + dx, y + dy))
        .collect();
    assert!(differing_inside(&at_block, &withdrawn, &near) > 50);
}

fn reference_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference")
        .join(name)
}

/// Compare with a committed image within a tolerance (anti-aliasing may differ slightly
/// across platforms); `STEP_UPDATE_REFERENCE=1` rewrites it.
fn check_reference(name: &str, png_bytes: &[u8]) {
    let path = reference_path(name);
    if std::env::var("STEP_UPDATE_REFERENCE").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, png_bytes).unwrap();
        return;
    }
    let want = std::fs::read(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run with STEP_UPDATE_REFERENCE=1)", path.display()));
    let (w0, h0, a) = decode(&want);
    let (w1, h1, b) = decode(png_bytes);
    assert_eq!((w0, h0), (w1, h1), "{name}: size");
    let total: u64 = a
        .iter()
        .zip(&b)
        .map(|(x, y)| u64::from(x.abs_diff(*y)))
        .sum();
    let mean = total as f64 / a.len() as f64;
    let far = a
        .chunks(3)
        .zip(b.chunks(3))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 32))
        .count();
    let frac = far as f64 / (a.len() / 3) as f64;
    assert!(
        mean < 2.0 && frac < 0.01,
        "{name}: mean diff {mean:.3}, {:.2}% pixels far off",
        frac * 100.0
    );
}

#[test]
fn images_match_the_committed_references() {
    let opts = RenderOptions::default();
    check_reference(
        "bridge.png",
        &render_state_png(&goal("Bridge"), &opts).unwrap(),
    );
    check_reference(
        "start-seed-3.png",
        &render_png(&start_layout(3), Arms::default(), &opts).unwrap(),
    );
}

#[test]
fn the_reference_check_can_fail() {
    // Guard against a tolerance that accepts anything: another state is far off.
    let want = decode(&std::fs::read(reference_path("bridge.png")).unwrap()).2;
    let other = decode(&render_state_png(&goal("Arch"), &RenderOptions::default()).unwrap()).2;
    let far = want
        .chunks(3)
        .zip(other.chunks(3))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 32))
        .count();
    assert!(far as f64 / (want.len() / 3) as f64 >= 0.01);
}

#[test]
fn storyboard_puts_states_side_by_side() {
    let opts = RenderOptions {
        width: 200,
        height: 150,
    };
    let states = [goal("Bridge"), goal("Arch")];
    let labels = ["Bridge".to_string(), "Arch".to_string()];
    let (w, h, rgb) = decode(&storyboard_png(&states, &labels, &opts).unwrap());
    // Two panels and the grey band between them; a caption band of at least 28 pixels.
    assert_eq!(w, 400 + step_sim::render::STORYBOARD_GAP);
    assert!(h >= 150 + 28);
    let px = |x: u32, y: u32| {
        let i = ((y * w + x) * 3) as usize;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    };
    assert_eq!(
        px(200 + step_sim::render::STORYBOARD_GAP / 2, 10),
        [190, 190, 190]
    );
    // The caption's ink reaches well above a 5-pixel label: count the rows with dark
    // pixels in the first panel's caption band.
    let inked_rows = (150..h)
        .filter(|&y| (0..200).any(|x| px(x, y).iter().all(|&c| c < 100)))
        .count();
    assert!(inked_rows >= 10, "caption only {inked_rows} pixels high");
    assert!(matches!(
        storyboard_png(&states, &labels[..1], &opts),
        Err(RenderError::LabelCount {
            states: 2,
            labels: 1
        })
    ));
}

/// Write the images a person should look at into `$STEP_RENDER_DUMP` (when set).
#[test]
fn dump_images_for_inspection() {
    let Ok(dir) = std::env::var("STEP_RENDER_DUMP") else {
        return;
    };
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    let opts = RenderOptions::default();
    let tasks = TaskSet::builtin().unwrap();
    for t in &tasks.tasks {
        let png = render_state_png(&t.goal, &opts).unwrap();
        std::fs::write(dir.join(format!("{}.png", t.name.replace(' ', "_"))), png).unwrap();
    }
    let l = start_layout(3);
    std::fs::write(
        dir.join("start.png"),
        render_png(&l, Arms::default(), &opts).unwrap(),
    )
    .unwrap();
    let s = to_abstract(&l, Arms::default()).unwrap();
    let step: StepAction = "Left: Pick block 2 | Right: Pick block 4".parse().unwrap();
    let (_, held) = outcomes(&s, &step)[0];
    std::fs::write(
        dir.join("held.png"),
        render_state_png(&held, &opts).unwrap(),
    )
    .unwrap();
    // A construction as the dataset generator records it: layouts from after_step.
    for name in ["Bridge", "Snake"] {
        let g = goal(name);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut layout = random_start(&mut rng);
        let mut s = to_abstract(&layout, Arms::default()).unwrap();
        for (k, (step, params)) in step_world::task::build_order(&g)
            .unwrap()
            .into_iter()
            .enumerate()
        {
            let next = step_world::apply(&s, &step, &params).unwrap();
            layout = step_sim::geometry::after_step(&layout, &s, &next, &mut rng).unwrap();
            s = next;
            if k % 3 == 1 || k % 3 == 2 {
                let png = render_png(&layout, s.arms, &opts).unwrap();
                std::fs::write(dir.join(format!("walk-{name}-{k:02}.png")), png).unwrap();
            }
        }
    }
    // Canonical layouts of states a random walk reaches (as a planner might predict).
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut s = to_abstract(&start_layout(21), Arms::default()).unwrap();
    let all = step_world::ArmAction::all();
    let mut k = 0;
    while k < 6 {
        let pick = |rng: &mut ChaCha8Rng| all[rand::Rng::random_range(rng, 0..all.len())];
        let step = StepAction::new(pick(&mut rng), pick(&mut rng));
        let outs = outcomes(&s, &step);
        if outs.is_empty() {
            continue;
        }
        s = outs[rand::Rng::random_range(&mut rng, 0..outs.len())].1;
        let built = s.iter().filter(|(_, b)| !b.is_neutral()).count();
        if let (true, Ok(png)) = (built >= 3, render_state_png(&s, &opts)) {
            std::fs::write(dir.join(format!("random-{k}.png")), png).unwrap();
            std::fs::write(dir.join(format!("random-{k}.json")), s.to_json_pretty()).unwrap();
            k += 1;
        }
    }
    let small = RenderOptions {
        width: 480,
        height: 360,
    };
    for (k, chunk) in tasks.tasks.chunks(4).enumerate() {
        let states: Vec<_> = chunk.iter().map(|t| t.goal).collect();
        let names: Vec<String> = chunk.iter().map(|t| t.name.clone()).collect();
        let png = storyboard_png(&states, &names, &small).unwrap();
        std::fs::write(dir.join(format!("goals{k}.png")), png).unwrap();
    }
}

/// Prints the time per 640×480 PNG (run with `--release -- --ignored`); asserts nothing.
#[test]
#[ignore]
fn print_render_time() {
    let opts = RenderOptions::default();
    let layouts: Vec<Layout> = (0..20).map(start_layout).collect();
    let goals: Vec<State> = TaskSet::builtin()
        .unwrap()
        .tasks
        .iter()
        .map(|t| t.goal)
        .collect();
    let t0 = std::time::Instant::now();
    let mut bytes = 0;
    for l in &layouts {
        bytes += render_png(l, Arms::default(), &opts).unwrap().len();
    }
    for _ in 0..3 {
        for g in &goals {
            bytes += render_state_png(g, &opts).unwrap().len();
        }
    }
    let n = layouts.len() + 3 * goals.len();
    let t = t0.elapsed();
    let t1 = std::time::Instant::now();
    for l in &layouts {
        let _ = render_rgba(l, Arms::default(), &opts).unwrap();
    }
    let raster = t1.elapsed() / layouts.len() as u32;
    eprintln!(
        "{n} images: {:?} per PNG (raster only {raster:?}), {} KiB per PNG",
        t / n as u32,
        bytes / n / 1024
    );
}
