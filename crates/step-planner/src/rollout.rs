//! Rollout arithmetic (SPEC §4.5): truncation at the first minimum of `d_T`, and the
//! assistance parameters of kept actions.

use step_scenario::Scenario;

/// How many predicted actions to keep given `d_t` = `d_T` of the current state followed by
/// the predicted states: the index of the first minimum. `0` means keep none (the current
/// state is already the closest, or `d_t` is empty).
pub fn keep_until_first_min(d_t: &[u32]) -> usize {
    let mut best = 0;
    for (i, &d) in d_t.iter().enumerate() {
        if d < d_t.get(best).copied().unwrap_or(u32::MAX) {
            best = i;
        }
    }
    best
}

/// The assistance parameters that take `before` to `after` with `step`: the outcome of
/// [`Scenario::outcomes`] whose objects equal `after`'s exactly. None when no outcome
/// reaches `after` (the nearest outcome is deliberately not used: the action is flagged
/// instead).
pub fn params_between<S: Scenario>(
    scn: &S,
    before: &S::State,
    step: &S::Step,
    after: &S::State,
) -> Option<S::Params> {
    scn.outcomes(before, step)
        .into_iter()
        .find(|(_, s)| scn.same_objects(s, after))
        .map(|(p, _)| p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::{StepAction, TaskSet, outcomes};

    fn b() -> step_scenario::Blocks {
        step_scenario::Blocks::new(std::sync::Arc::new(TaskSet::builtin().unwrap()))
    }

    #[test]
    fn first_minimum() {
        // ties: keep the first minimum
        assert_eq!(keep_until_first_min(&[8, 6, 4, 4, 5]), 2);
        // a rise after the minimum
        assert_eq!(keep_until_first_min(&[8, 7, 3, 6, 9]), 2);
        // immediate zero: current state is the goal, keep none
        assert_eq!(keep_until_first_min(&[0, 1, 0]), 0);
        // all rising: keep none
        assert_eq!(keep_until_first_min(&[5, 6, 7]), 0);
        // reach zero at the end
        assert_eq!(keep_until_first_min(&[4, 3, 2, 1, 0]), 4);
        assert_eq!(keep_until_first_min(&[]), 0);
        assert_eq!(keep_until_first_min(&[3]), 0);
    }

    #[test]
    fn params_match_exactly_or_none() {
        let s = step_world::task::flat_start();
        let pick: StepAction = "Left: Pick block 1 | Right: Idle".parse().unwrap();
        let (p, held) = outcomes(&s, &pick).remove(0);
        assert_eq!(params_between(&b(), &s, &pick, &held), Some(p));
        let place: StepAction = "Left: Stand block 1 | Right: Idle".parse().unwrap();
        let outs = outcomes(&held, &place);
        assert_eq!(outs.len(), 2);
        assert_eq!(
            params_between(&b(), &held, &place, &outs[1].1),
            Some(outs[1].0)
        );
        // a state the action cannot reach: no params
        assert_eq!(params_between(&b(), &held, &place, &s), None);
    }
}
