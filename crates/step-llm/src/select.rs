//! Choosing one of the `n` samples of a response.
//!
//! The paper keeps the sample with the highest total log-probability. Endpoints that
//! return no log-probabilities cannot be ranked that way: the log-probability rules then
//! fall back to a majority vote, and the [`SelectionReason`] says so, so reports can tell
//! a logprob-selected answer from a voted one.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::LlmError;
use crate::types::Choice;

/// How to pick one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Highest total token log-probability (the paper's rule).
    #[default]
    MaxLogprob,
    /// Highest mean token log-probability (length-normalised).
    MeanLogprob,
    /// The most frequent normalised answer.
    MajorityVote,
    /// The first sample.
    First,
}

impl Selection {
    /// All rules, for help texts.
    pub const ALL: [Selection; 4] = [
        Selection::MaxLogprob,
        Selection::MeanLogprob,
        Selection::MajorityVote,
        Selection::First,
    ];

    /// The rule's name (`max_logprob`, `mean_logprob`, `majority_vote`, `first`).
    pub fn name(&self) -> &'static str {
        match self {
            Selection::MaxLogprob => "max_logprob",
            Selection::MeanLogprob => "mean_logprob",
            Selection::MajorityVote => "majority_vote",
            Selection::First => "first",
        }
    }
}

impl std::fmt::Display for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Selection {
    type Err = String;

    /// Accepts the names with `_` or `-`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let norm = s.trim().to_ascii_lowercase().replace('-', "_");
        Selection::ALL
            .into_iter()
            .find(|r| r.name() == norm)
            .ok_or_else(|| {
                format!(
                    "unknown selection rule {s:?} (expected one of: {})",
                    Selection::ALL.map(|r| r.name()).join(", ")
                )
            })
    }
}

/// Why a sample was chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case")]
pub enum SelectionReason {
    /// Highest total log-probability.
    MaxLogprob {
        /// The winner's total log-probability.
        total: f64,
    },
    /// Highest mean log-probability.
    MeanLogprob {
        /// The winner's mean log-probability.
        mean: f64,
    },
    /// Majority vote over normalised answers.
    MajorityVote {
        /// Samples that agreed with the winner.
        votes: usize,
        /// Samples with a valid (normalisable) answer.
        valid: usize,
        /// Samples in total.
        of: usize,
        /// The rule that was asked for, when the vote is a fallback (no logprobs).
        fallback_from: Option<Selection>,
    },
    /// The first sample (asked for, or the only one).
    First,
}

impl SelectionReason {
    /// Whether the asked-for rule could not be applied.
    pub fn is_fallback(&self) -> bool {
        matches!(
            self,
            Self::MajorityVote {
                fallback_from: Some(_),
                ..
            }
        )
    }
}

/// The chosen sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selected {
    /// Index into the response's choices.
    pub index: usize,
    /// Why.
    pub reason: SelectionReason,
}

/// Default normaliser: the trimmed text.
pub fn trimmed(text: &str) -> Option<String> {
    Some(text.trim().to_owned())
}

fn finite_or_neg_inf(x: f64) -> f64 {
    if x.is_nan() { f64::NEG_INFINITY } else { x }
}

impl Selection {
    /// Picks a sample; majority vote compares the trimmed texts.
    pub fn select(&self, choices: &[Choice]) -> Result<Selected, LlmError> {
        self.select_with(choices, &trimmed)
    }

    /// Picks a sample; majority vote compares `normalise(text)` (e.g. the parsed value
    /// as a canonical string). A sample whose normalisation is `None` (unparseable)
    /// gets no vote. Ties go to the earliest sample.
    pub fn select_with(
        &self,
        choices: &[Choice],
        normalise: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Selected, LlmError> {
        if choices.is_empty() {
            return Err(LlmError::NoChoices {
                model: String::new(),
            });
        }
        let all_logprobs = choices.iter().all(|c| c.logprobs.is_some());
        match self {
            Selection::First => Ok(Selected {
                index: 0,
                reason: SelectionReason::First,
            }),
            Selection::MajorityVote => Ok(majority(choices, normalise, None)),
            Selection::MaxLogprob | Selection::MeanLogprob if !all_logprobs => {
                Ok(majority(choices, normalise, Some(*self)))
            }
            Selection::MaxLogprob => {
                let (index, total) =
                    best(choices, |c| c.total_logprob().unwrap_or(f64::NEG_INFINITY));
                Ok(Selected {
                    index,
                    reason: SelectionReason::MaxLogprob { total },
                })
            }
            Selection::MeanLogprob => {
                let (index, mean) = best(choices, |c| match &c.logprobs {
                    Some(l) if !l.is_empty() => l.iter().sum::<f64>() / l.len() as f64,
                    _ => f64::NEG_INFINITY,
                });
                Ok(Selected {
                    index,
                    reason: SelectionReason::MeanLogprob { mean },
                })
            }
        }
    }
}

fn best(choices: &[Choice], score: impl Fn(&Choice) -> f64) -> (usize, f64) {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, c) in choices.iter().enumerate() {
        let s = finite_or_neg_inf(score(c));
        if i == 0 || s > best.1 {
            best = (i, s);
        }
    }
    best
}

fn majority(
    choices: &[Choice],
    normalise: &dyn Fn(&str) -> Option<String>,
    fallback_from: Option<Selection>,
) -> Selected {
    // answer -> (votes, first index)
    let mut tally: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut valid = 0;
    for (i, c) in choices.iter().enumerate() {
        if let Some(key) = normalise(&c.text) {
            valid += 1;
            tally.entry(key).or_insert((0, i)).0 += 1;
        }
    }
    let (votes, index) = tally
        .values()
        .copied()
        .max_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)))
        .unwrap_or((0, 0));
    Selected {
        index,
        reason: SelectionReason::MajorityVote {
            votes,
            valid,
            of: choices.len(),
            fallback_from,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lp(t: &str, l: &[f64]) -> Choice {
        Choice::with_logprobs(t, l.to_vec())
    }

    #[test]
    fn max_and_mean_differ_on_length() {
        let c = vec![lp("long", &[-0.1, -0.1, -0.1, -0.1]), lp("short", &[-0.3])];
        assert_eq!(Selection::MaxLogprob.select(&c).unwrap().index, 1);
        assert_eq!(Selection::MeanLogprob.select(&c).unwrap().index, 0);
    }

    #[test]
    fn no_logprobs_falls_back_to_vote() {
        let c = vec![Choice::text("a"), Choice::text(" b"), Choice::text("b ")];
        let s = Selection::MaxLogprob.select(&c).unwrap();
        assert_eq!(s.index, 1);
        assert!(s.reason.is_fallback());
        assert!(matches!(
            s.reason,
            SelectionReason::MajorityVote {
                votes: 2,
                valid: 3,
                of: 3,
                ..
            }
        ));
    }

    #[test]
    fn vote_uses_normaliser_and_skips_invalid() {
        let c = vec![
            Choice::text("{\"a\":1, \"b\":2}"),
            Choice::text("not json"),
            Choice::text("{\"b\":2,\"a\":1}"),
            Choice::text("{\"a\":3}"),
        ];
        let norm = |t: &str| {
            serde_json::from_str::<serde_json::Value>(t)
                .ok()
                .map(|v| v.to_string())
        };
        let s = Selection::MajorityVote.select_with(&c, &norm).unwrap();
        assert_eq!(s.index, 0);
        assert!(matches!(
            s.reason,
            SelectionReason::MajorityVote {
                votes: 2,
                valid: 3,
                of: 4,
                fallback_from: None
            }
        ));
    }

    #[test]
    fn names_round_trip() {
        for r in Selection::ALL {
            assert_eq!(r.to_string().parse::<Selection>().unwrap(), r);
        }
        assert_eq!(
            "max-logprob".parse::<Selection>().unwrap(),
            Selection::MaxLogprob
        );
        assert!("best".parse::<Selection>().is_err());
    }

    #[test]
    fn ties_go_to_earliest_and_nan_loses() {
        let c = vec![lp("x", &[f64::NAN]), lp("y", &[-1.0]), lp("z", &[-1.0])];
        assert_eq!(Selection::MaxLogprob.select(&c).unwrap().index, 1);
        let v = vec![Choice::text("p"), Choice::text("q")];
        assert_eq!(Selection::MajorityVote.select(&v).unwrap().index, 0);
        assert!(Selection::First.select(&[]).is_err());
    }
}
