//! Cutting a recorded instance into a hand-over (SPEC §6).
//!
//! At task completion `x` % the operator has done the first `k = round(x·n/100)` of its
//! `n` steps, clamped to `1..=n−1` so that something was done and something remains. The
//! planner is given `A_1..A_k` and the image `I_k`, nothing else; the evaluation keeps
//! the ground truth (`T`, `S_k`, `A_{k+1}..A_n`, `S_n`, `Tp_k`) in the instance, for the
//! scorer. Only the ablations and the oracle are handed part of it, explicitly
//! ([`give_truth`]).
//!
//! [`scene_index`] is how the simulated model sees a dataset's images: every image `I_i`
//! of every instance, by the hash of its bytes, mapped to the state `S_i` it was
//! rendered from.

use step_planner::{Example, ExamplePool, ExamplePoolOf, HandOver, HandOverOf, SceneIndex};
use step_scenario::Scenario;

use crate::error::EvalError;
use crate::recorded::{Recorded, Recordings};

/// Completion at which example-pool instances are cut for the in-context examples.
pub const EXAMPLE_COMPLETION_PCT: u32 = 50;

/// `k = round(pct·n/100)` (halves round up), clamped to `1..=n−1`. For `n < 2` there is
/// no such `k`; the result is then `min(1, n)` and [`hand_over`] refuses the instance.
pub fn cut(n: usize, pct: u32) -> usize {
    if n < 2 {
        return n.min(1);
    }
    let k = (n as u64 * u64::from(pct) + 50) / 100;
    let k = usize::try_from(k).unwrap_or(n);
    k.clamp(1, n - 1)
}

fn read_image<S: Scenario>(
    ds: &Recordings<S>,
    inst: &Recorded<S>,
    k: usize,
) -> Result<Vec<u8>, EvalError> {
    let path = ds.image_path(inst, k).ok_or_else(|| EvalError::Instance {
        instance: inst.id.clone(),
        message: format!("no image I_{k}: the dataset has no images (generate it with images)"),
    })?;
    // Read through `step_io` (a regular file inside the dataset, within the image caps)
    // and decoded whole: a truncated image fails here, naming its file, before any call.
    Ok(step_io::read_png(&path, Some(&ds.dir))?.bytes)
}

/// The hand-over of `inst` at `completion_pct` %: `A_1..A_k` and `I_k`, nothing given.
pub fn hand_over<S: Scenario>(
    ds: &Recordings<S>,
    inst: &Recorded<S>,
    completion_pct: u32,
) -> Result<HandOverOf<S>, EvalError> {
    let n = inst.len();
    if n < 2 {
        return Err(EvalError::Instance {
            instance: inst.id.clone(),
            message: format!("{n} recorded steps: a hand-over needs at least 2"),
        });
    }
    let k = cut(n, completion_pct);
    if inst.state(k).is_none() {
        return Err(EvalError::Instance {
            instance: inst.id.clone(),
            message: format!("no state S_{k}"),
        });
    }
    let image_png = read_image(ds, inst, k)?;
    Ok(HandOver::new(inst.history(k).to_vec(), image_png))
}

/// Gives the hand-over of `inst` after `k` steps its true task (`task`) and its true
/// current state `S_k` (`state`), for the ground-truth ablations (`--gt-task`,
/// `--gt-state`) and the oracle. The planner uses a given value instead of estimating
/// it; nothing else of the truth is handed over.
pub fn give_truth<S: Scenario>(
    h: &mut HandOverOf<S>,
    inst: &Recorded<S>,
    k: usize,
    task: bool,
    state: bool,
) {
    if task {
        h.given_task = Some(inst.task.clone());
    }
    if state {
        h.given_state = inst.state(k).cloned();
    }
}

/// Every image of the dataset, by the hash of its bytes, with the state it shows: what
/// the simulated model can see. Empty for a dataset without images. An image file that
/// is missing or unreadable, outside the dataset, over the image caps or without a PNG
/// header is an error naming it. Scene images are only hashed, never sent, so they are
/// not decoded here (the hand-over image the model is sent is, in [`hand_over`]).
pub fn scene_index<S: Scenario>(ds: &Recordings<S>) -> Result<SceneIndex<S>, EvalError> {
    let mut index = SceneIndex::<S>::default();
    for inst in &ds.instances {
        for (i, state) in inst.states.iter().enumerate() {
            let Some(path) = ds.image_path(inst, i) else {
                continue;
            };
            let png = step_io::read_bytes_in(&ds.dir, &path, step_io::Kind::Image)?;
            step_io::png_size(&png).map_err(|reason| step_io::ReadError {
                file: path.display().to_string(),
                reason,
            })?;
            index.insert(&png, state.clone());
        }
    }
    Ok(index)
}

/// The dataset's example pool as in-context examples, each cut at
/// [`EXAMPLE_COMPLETION_PCT`] % with its image `I_k`. Instances with fewer than two steps
/// are skipped (they cannot be cut).
pub fn example_pool<S: Scenario>(ds: &Recordings<S>) -> Result<ExamplePoolOf<S>, EvalError> {
    let mut examples = Vec::new();
    for inst in ds.example_pool() {
        if inst.len() < 2 {
            continue;
        }
        let k = cut(inst.len(), EXAMPLE_COMPLETION_PCT);
        examples.push(Example {
            id: inst.id.clone(),
            task: inst.task.clone(),
            actions: inst.history(k).to_vec(),
            image_png: read_image(ds, inst, k)?,
            states: inst.states.clone(),
            remaining: inst.remaining(k).to_vec(),
        });
    }
    Ok(ExamplePool::new(examples))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cut_rounds_and_clamps() {
        assert_eq!(cut(10, 30), 3);
        assert_eq!(cut(10, 50), 5);
        assert_eq!(cut(10, 90), 9);
        // round half up: 7 * 50 / 100 = 3.5 -> 4
        assert_eq!(cut(7, 50), 4);
        assert_eq!(cut(7, 30), 2); // 2.1
        assert_eq!(cut(7, 90), 6); // 6.3
        // clamped to 1..=n-1
        assert_eq!(cut(3, 0), 1);
        assert_eq!(cut(3, 10), 1);
        assert_eq!(cut(3, 100), 2);
        assert_eq!(cut(2, 90), 1);
        assert_eq!(cut(1, 50), 1);
        assert_eq!(cut(0, 50), 0);
    }
}
