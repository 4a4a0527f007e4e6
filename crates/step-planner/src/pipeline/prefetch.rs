//! Queries sent before the rollout loop asks for them, for the speculative and streaming
//! schedules ([`crate::Schedule::Speculative`], [`crate::Schedule::Streaming`]): the propagations along
//! the states the world rules guess, and the next rollout's action prediction. An answer
//! is only ever used for exactly the request the sequential loop would send, so these
//! schedules change the time, never the plan.

use futures_util::StreamExt;
use futures_util::future::BoxFuture;
use futures_util::stream::FuturesUnordered;
use step_llm::Delta;
use step_scenario::Scenario;

use super::{Pipeline, Propagated};
use crate::config::Propagation;
use crate::error::PlannerError;
use crate::result::StageFailure;
use crate::rollout::keep_until_first_min;
use crate::stream::{AgreedSteps, Streamed};

impl<S: Scenario> Pipeline<S> {
    /// Propagation of `actions` from `state`, all put in flight at once in `prefetch`,
    /// along the guessed states ([`guess_state`]). With early stop the guessed path ends
    /// at the first guessed state at the goal (the sequential loop does not propagate
    /// from there; `state` itself is not one, the loop checked it).
    pub(super) fn speculate<'a>(
        &'a self,
        task: &'a S::Task,
        history: &[S::Step],
        state: S::State,
        actions: &[S::Step],
        prefetch: &mut Prefetch<'a, S>,
    ) {
        let mut guess = Guess::new(history, state);
        for action in actions.iter().cloned() {
            if !self.guess_next(task, &mut guess, action, prefetch) {
                break;
            }
        }
    }

    /// Speculative schedules: the next rollout's action prediction, put in flight now
    /// for the history the rules guess this rollout will keep — the prefix up to the
    /// first minimum of `d_T` along the guessed states — unless that rollout would not
    /// happen (nothing kept, or the goal reached). Used only if the history kept is
    /// exactly the guess.
    pub(super) fn speculate_next_rollout<'a>(
        &'a self,
        task: &'a S::Task,
        history: &[S::Step],
        state: S::State,
        predicted: &[S::Step],
        prefetch: &mut Prefetch<'a, S>,
    ) {
        let mut d_t = vec![self.d(task, &state)];
        let mut at = state;
        let mut hist = history.to_vec();
        for action in predicted {
            if self.config.early_stop && d_t.last() == Some(&0) {
                break;
            }
            at = self.guess_state(task, &hist, &at, action);
            hist.push(action.clone());
            d_t.push(self.d(task, &at));
        }
        let kept = keep_until_first_min(&d_t);
        if kept == 0 || d_t.get(kept) == Some(&0) {
            return;
        }
        let mut next: Vec<S::Step> = history.to_vec();
        next.extend(predicted.iter().take(kept).cloned());
        let asked = next.clone();
        prefetch.start_prediction(
            next,
            Box::pin(async move { self.predict_actions(task, &asked, None).await }),
        );
    }

    /// Puts the propagation of `action` from the guessed state in flight and advances
    /// the guess by the rules; false once the guessed path has ended.
    fn guess_next<'a>(
        &'a self,
        task: &'a S::Task,
        guess: &mut Guess<S>,
        action: S::Step,
        prefetch: &mut Prefetch<'a, S>,
    ) -> bool {
        let Some(s) = guess.at.take() else {
            return false;
        };
        if self.config.early_stop && self.d(task, &s) == 0 && guess.history.len() > guess.start {
            return false;
        }
        let asked = guess.history.clone();
        let key = PropKey {
            history: asked.clone(),
            state: s.clone(),
            action: action.clone(),
        };
        guess.at = Some(self.guess_state(task, &guess.history, &s, &action));
        guess.history.push(action.clone());
        prefetch.start(
            key,
            Box::pin(async move { self.propagate(task, &asked, &s, &action).await }),
        );
        true
    }

    /// An action prediction whose steps start propagating (into `prefetch`, along the
    /// guessed states from `state`) while it is still being generated.
    pub(super) async fn predict_streamed<'a>(
        &'a self,
        task: &'a S::Task,
        history: &[S::Step],
        state: S::State,
        prefetch: &mut Prefetch<'a, S>,
    ) -> Result<Result<Vec<S::Step>, StageFailure>, PlannerError> {
        use std::future::Future;
        use std::task::Poll;
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let agreed = AgreedSteps::new(
            std::sync::Arc::clone(&self.scenario),
            usize::try_from(self.config.n).unwrap_or(1),
            tx,
        );
        let sink = move |d: Delta<'_>| agreed.push(d);
        let prediction = self.predict_actions(task, history, Some(&sink));
        let mut prediction = std::pin::pin!(prediction);
        let mut guess = Guess::new(history, state.clone());
        enum Event<T, Sp> {
            Done(T),
            Announced(Streamed<Sp>),
        }
        loop {
            let event = std::future::poll_fn(|cx| {
                if let Poll::Ready(p) = prediction.as_mut().poll(cx) {
                    return Poll::Ready(Event::Done(p));
                }
                prefetch.poll_running(cx);
                match rx.poll_recv(cx) {
                    Poll::Ready(Some(m)) => Poll::Ready(Event::Announced(m)),
                    _ => Poll::Pending,
                }
            })
            .await;
            match event {
                Event::Done(p) => {
                    // The steps not announced while streaming are sent now, as the
                    // speculative schedule sends a whole prediction's (the announced
                    // ones are in flight already: same keys).
                    if let Ok(Ok(steps)) = &p {
                        self.speculate(task, history, state.clone(), steps, prefetch);
                    }
                    return p;
                }
                Event::Announced(Streamed::Restart) => guess = Guess::new(history, state.clone()),
                Event::Announced(Streamed::Step(step)) => {
                    self.guess_next(task, &mut guess, step, prefetch);
                }
            }
        }
    }
}

/// A propagation request: exactly what [`Pipeline::propagate`] is asked.
pub(super) struct PropKey<S: Scenario> {
    pub(super) history: Vec<S::Step>,
    pub(super) state: S::State,
    pub(super) action: S::Step,
}

impl<S: Scenario> Clone for PropKey<S> {
    fn clone(&self) -> Self {
        Self {
            history: self.history.clone(),
            state: self.state.clone(),
            action: self.action.clone(),
        }
    }
}

impl<S: Scenario> PartialEq for PropKey<S> {
    fn eq(&self, other: &Self) -> bool {
        self.history == other.history && self.state == other.state && self.action == other.action
    }
}

/// Where a guessed propagation path is: the history so far and the guessed state (None
/// once the path has ended).
struct Guess<S: Scenario> {
    start: usize,
    history: Vec<S::Step>,
    at: Option<S::State>,
}

impl<S: Scenario> Guess<S> {
    fn new(history: &[S::Step], state: S::State) -> Self {
        Self {
            start: history.len(),
            history: history.to_vec(),
            at: Some(state),
        }
    }
}

enum Slot<T> {
    Running,
    Done(T),
}

/// Answers by request: those in flight and those done, not yet taken.
struct Pending<'a, K, V> {
    slots: Vec<(K, Slot<V>)>,
    running: FuturesUnordered<BoxFuture<'a, (K, V)>>,
}

impl<K, V> Default for Pending<'_, K, V> {
    fn default() -> Self {
        Self {
            slots: Vec::new(),
            running: FuturesUnordered::new(),
        }
    }
}

impl<'a, K: PartialEq + Clone + Send + 'a, V: 'a> Pending<'a, K, V> {
    pub(super) fn has(&self, key: &K) -> bool {
        self.slots.iter().any(|(k, _)| k == key)
    }

    /// Puts `answer` in flight for `key`, unless it already is.
    pub(super) fn start(&mut self, key: K, answer: BoxFuture<'a, V>) {
        if self.has(&key) {
            return;
        }
        self.slots.push((key.clone(), Slot::Running));
        self.running
            .push(Box::pin(async move { (key, answer.await) }));
    }

    /// Cancels what is still running (finished answers stay).
    pub(super) fn cancel_running(&mut self) {
        self.running = FuturesUnordered::new();
        self.slots.retain(|(_, s)| matches!(s, Slot::Done(_)));
    }

    /// Drives the running calls; stores those that finish.
    fn poll_running(&mut self, cx: &mut std::task::Context<'_>) {
        while let std::task::Poll::Ready(Some((key, answer))) = self.running.poll_next_unpin(cx) {
            if let Some((_, slot)) = self.slots.iter_mut().find(|(k, _)| *k == key) {
                *slot = Slot::Done(answer);
            }
        }
    }

    fn is_done(&self, key: &K) -> bool {
        self.slots
            .iter()
            .any(|(k, s)| k == key && matches!(s, Slot::Done(_)))
    }

    /// Removes and returns the finished answer for `key`.
    fn take_done(&mut self, key: &K) -> Option<V> {
        let i = self
            .slots
            .iter()
            .position(|(k, s)| k == key && matches!(s, Slot::Done(_)))?;
        match self.slots.remove(i).1 {
            Slot::Done(v) => Some(v),
            Slot::Running => None,
        }
    }
}

/// Queries put in flight before the loop asks for them (speculative and streaming
/// schedules), by request: propagations, and the next rollout's action prediction (by
/// history). The loop takes an answer only for the request it would send itself, so a
/// prefetched answer is never used for anything else. Dropping it, or
/// [`Self::cancel_running`], cancels the calls still running: they leave no call record
/// (a real endpoint may still bill them).
pub(super) struct Prefetch<'a, S: Scenario> {
    propagations: Pending<'a, PropKey<S>, Answer<S>>,
    predictions: Pending<'a, Vec<S::Step>, Prediction<S>>,
}

impl<S: Scenario> Default for Prefetch<'_, S> {
    fn default() -> Self {
        Self {
            propagations: Pending::default(),
            predictions: Pending::default(),
        }
    }
}

impl<'a, S: Scenario> Prefetch<'a, S> {
    pub(super) fn has(&self, key: &PropKey<S>) -> bool {
        self.propagations.has(key)
    }

    /// Puts the propagation `answer` in flight for `key`, unless it already is.
    pub(super) fn start(&mut self, key: PropKey<S>, answer: BoxFuture<'a, Answer<S>>) {
        self.propagations.start(key, answer);
    }

    /// Puts the action prediction after `history` in flight, unless it already is.
    pub(super) fn start_prediction(
        &mut self,
        history: Vec<S::Step>,
        answer: BoxFuture<'a, Prediction<S>>,
    ) {
        self.predictions.start(history, answer);
    }

    /// Cancels the propagations still running (finished answers and predictions stay).
    pub(super) fn cancel_running(&mut self) {
        self.propagations.cancel_running();
    }

    /// Drives every running call; stores those that finish.
    fn poll_running(&mut self, cx: &mut std::task::Context<'_>) {
        self.propagations.poll_running(cx);
        self.predictions.poll_running(cx);
    }

    /// Drives every running call until `done` holds (or nothing runs any more).
    async fn drive_until(&mut self, done: impl Fn(&Self) -> bool) {
        std::future::poll_fn(|cx| {
            self.poll_running(cx);
            let idle = self.propagations.running.is_empty() && self.predictions.running.is_empty();
            if done(self) || idle {
                std::task::Poll::Ready(())
            } else {
                std::task::Poll::Pending
            }
        })
        .await;
    }

    /// Awaits `f` while driving the calls in flight.
    pub(super) async fn alongside<F: std::future::Future>(&mut self, f: F) -> F::Output {
        let mut f = std::pin::pin!(f);
        std::future::poll_fn(|cx| {
            if let std::task::Poll::Ready(v) = f.as_mut().poll(cx) {
                return std::task::Poll::Ready(v);
            }
            self.poll_running(cx);
            std::task::Poll::Pending
        })
        .await
    }

    /// The propagation answer for `key`, waiting for it if it is running; None if it
    /// was never started (or was cancelled).
    pub(super) async fn take(&mut self, key: &PropKey<S>) -> Option<Answer<S>> {
        if !self.propagations.has(key) {
            return None;
        }
        self.drive_until(|p| p.propagations.is_done(key)).await;
        self.propagations.take_done(key)
    }

    /// The prefetched action prediction after `history`, waiting for it if it is
    /// running; None if none was started.
    pub(super) async fn take_prediction(&mut self, history: &[S::Step]) -> Option<Prediction<S>> {
        let key = history.to_vec();
        if !self.predictions.has(&key) {
            return None;
        }
        self.drive_until(|p| p.predictions.is_done(&key)).await;
        self.predictions.take_done(&key)
    }
}

/// The outcome of one action-prediction query.
pub(super) type Prediction<S> =
    Result<Result<Vec<<S as Scenario>::Step>, StageFailure>, PlannerError>;

/// The outcome of one propagation query.
pub(super) type Answer<S> =
    Result<Result<Propagated<<S as Scenario>::State>, StageFailure>, PlannerError>;

impl<S: Scenario> Pipeline<S> {
    /// The guess of the state the model gives after `action` (taken after `history`):
    /// the outcome an optimal builder of the task would pick (the rule the simulated
    /// model follows too), or, when the rules reject the action, the objects unchanged
    /// (what a model answers for an action that cannot be executed: "nothing
    /// changes"), with the hidden part the parser gives a free-form answer (implied by
    /// the history) or, in rule-guided propagation, the state exactly as it was. A
    /// guess only decides what is sent early; an answer is used only for the request
    /// the loop itself would send.
    fn guess_state(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
    ) -> S::State {
        match self.scenario.best_outcome(task, state, action) {
            Some(next) => next,
            None if self.config.propagation == Propagation::RuleGuided => state.clone(),
            None => {
                let mut after = history.to_vec();
                after.push(action.clone());
                self.scenario.with_hidden_after(state, &after)
            }
        }
    }
}
