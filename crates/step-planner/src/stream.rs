//! Reading a streamed action prediction: the steps every sample agrees on, as soon as
//! their lines are complete.
//!
//! A query draws `n` samples and the runner keeps one of them, which is known only once
//! all have finished. A step is therefore announced only when **every** one of the `n`
//! samples has completed that line and all of them parse it, and the steps before it,
//! to the same [`StepAction`](step_world::StepAction)s: whichever sample is then kept, its action list starts
//! with the announced steps, so work started on them (propagation) is work the
//! unstreamed pipeline would also do. Lines are read with
//! [`crate::parse::parse_action_line`], the parser of the final answer. A line that does
//! not parse in some sample ends the announcements for that answer (it will be rejected
//! or is ambiguous). [`step_llm::Delta::Restart`] (a retried call, a re-ask) clears
//! everything and is passed on, so the consumer restarts too.

use std::sync::{Arc, Mutex};

use step_llm::Delta;
use step_scenario::Scenario;
use tokio::sync::mpsc::UnboundedSender;

use crate::parse::parse_action_line;

/// What a streamed prediction announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Streamed<Sp> {
    /// The next step all samples agree on (in order: the first, the second, …).
    Step(Sp),
    /// The answer starts again from nothing: forget the steps announced so far.
    Restart,
}

/// One sample's text so far and the steps of its complete lines.
#[derive(Debug)]
struct Sample<Sp> {
    text: String,
    /// Bytes of `text` already split into lines.
    read: usize,
    steps: Vec<Sp>,
    /// A complete line did not parse.
    broken: bool,
}

impl<Sp> Default for Sample<Sp> {
    fn default() -> Self {
        Self {
            text: String::new(),
            read: 0,
            steps: Vec::new(),
            broken: false,
        }
    }
}

impl<Sp> Sample<Sp> {
    fn push<S: Scenario<Step = Sp>>(&mut self, scn: &S, delta: &str) {
        self.text.push_str(delta);
        while let Some(end) = self.text[self.read..].find('\n') {
            let line = &self.text[self.read..self.read + end];
            match parse_action_line(scn, line) {
                None => {}
                Some(Ok(step)) if !self.broken => self.steps.push(step),
                Some(_) => self.broken = true,
            }
            self.read += end + 1;
        }
    }
}

#[derive(Debug)]
struct Agreement<Sp> {
    samples: Vec<Sample<Sp>>,
    announced: usize,
    stopped: bool,
}

impl<Sp> Default for Agreement<Sp> {
    fn default() -> Self {
        Self {
            samples: Vec::new(),
            announced: 0,
            stopped: false,
        }
    }
}

/// The sink of a streamed action prediction (see the module docs).
pub struct AgreedSteps<S: Scenario> {
    scn: Arc<S>,
    n: usize,
    state: Mutex<Agreement<S::Step>>,
    out: UnboundedSender<Streamed<S::Step>>,
}

impl<S: Scenario> AgreedSteps<S> {
    /// A reader for `n` samples of steps of `scn`, announcing to `out`.
    pub fn new(scn: Arc<S>, n: usize, out: UnboundedSender<Streamed<S::Step>>) -> Self {
        Self {
            scn,
            n: n.max(1),
            state: Mutex::new(Agreement::default()),
            out,
        }
    }

    /// Takes one delta of the streamed answer.
    pub fn push(&self, delta: Delta<'_>) {
        let Ok(mut st) = self.state.lock() else {
            return;
        };
        match delta {
            Delta::Restart => {
                *st = Agreement::default();
                // A closed receiver only means nobody listens any more.
                let _ = self.out.send(Streamed::Restart);
            }
            Delta::Text { sample, text } => {
                if sample >= self.n {
                    return;
                }
                if st.samples.len() < self.n {
                    st.samples.resize_with(self.n, Sample::default);
                }
                if let Some(s) = st.samples.get_mut(sample) {
                    s.push(self.scn.as_ref(), text);
                }
                while !st.stopped {
                    let i = st.announced;
                    let mut agreed: Option<S::Step> = None;
                    let mut ready = true;
                    for s in &st.samples {
                        match s.steps.get(i) {
                            Some(step) if agreed.as_ref().is_none_or(|a| a == step) => {
                                agreed = Some(step.clone());
                            }
                            Some(_) => {
                                st.stopped = true;
                                ready = false;
                                break;
                            }
                            None => {
                                // A broken sample will never give line i.
                                st.stopped = s.broken;
                                ready = false;
                                break;
                            }
                        }
                    }
                    match agreed {
                        Some(step) if ready => {
                            st.announced += 1;
                            let _ = self.out.send(Streamed::Step(step));
                        }
                        _ => break,
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::StepAction;

    fn blocks() -> Arc<step_scenario::Blocks> {
        Arc::new(step_scenario::Blocks::new(Arc::new(
            step_world::TaskSet::builtin().unwrap(),
        )))
    }

    type Announced = Streamed<StepAction>;

    fn drain(rx: &mut tokio::sync::mpsc::UnboundedReceiver<Announced>) -> Vec<Announced> {
        let mut v = Vec::new();
        while let Ok(x) = rx.try_recv() {
            v.push(x);
        }
        v
    }

    fn step(t: &str) -> Announced {
        Streamed::Step(t.parse().unwrap())
    }

    #[test]
    fn a_step_is_announced_once_every_sample_completed_the_same_line() {
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let a = AgreedSteps::new(blocks(), 2, tx);
        let text = |sample, text| Delta::Text { sample, text };
        a.push(text(
            0,
            "```\n1. Left: Pick block 1 | Right: Idle\n2. Left: Lie",
        ));
        assert_eq!(drain(&mut rx), vec![], "sample 1 has no line yet");
        a.push(text(1, "1) Left: Pick block 1 | Right: Idle"));
        assert_eq!(drain(&mut rx), vec![], "its line is not complete");
        a.push(text(1, "\n2. Left: Lie block 1 | Right: Idle\n"));
        assert_eq!(
            drain(&mut rx),
            vec![step("Left: Pick block 1 | Right: Idle")]
        );
        a.push(text(
            0,
            " block 1 | Right: Idle\n3. Left: Withdraw | Right: Idle\n",
        ));
        assert_eq!(
            drain(&mut rx),
            vec![step("Left: Lie block 1 | Right: Idle")]
        );
        // the samples disagree on line 3: nothing more, even if they agree later
        a.push(text(
            1,
            "3. Left: Idle | Right: Pick block 2\n4. Left: Idle | Right: Idle\n",
        ));
        a.push(text(0, "4. Left: Idle | Right: Idle\n"));
        assert_eq!(drain(&mut rx), vec![]);
        // a restart clears everything and is passed on
        a.push(Delta::Restart);
        a.push(text(0, "Left: Idle | Right: Pick block 2\n"));
        a.push(text(1, "Left: Idle | Right: Pick block 2\n"));
        assert_eq!(
            drain(&mut rx),
            vec![Streamed::Restart, step("Left: Idle | Right: Pick block 2")]
        );
    }

    #[test]
    fn a_line_that_does_not_parse_ends_the_announcements() {
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let a = AgreedSteps::new(blocks(), 1, tx);
        a.push(Delta::Text {
            sample: 0,
            text: "Left: Pick block 1 | Right: Idle\nthen stack it\nLeft: Idle | Right: Idle\n",
        });
        assert_eq!(
            drain(&mut rx),
            vec![step("Left: Pick block 1 | Right: Idle")]
        );
        // samples beyond n are ignored
        a.push(Delta::Text {
            sample: 3,
            text: "Left: Idle | Right: Idle\n",
        });
        assert_eq!(drain(&mut rx), vec![]);
    }
}
