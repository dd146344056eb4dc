//! Run configurations: the TOML files in `configs/` (`[problem]`, `[model]`, `[train]`,
//! `[safety_filter]`).
//! `[problem]` is described in [`crate::problem::scenario`].
//!
//! User-written TOML is read with `deny_unknown_fields`, so a misspelt key is an error that names
//! the file, the key and the allowed keys; values are then range-checked. The resolved config
//! (every default filled in) is saved in the run directory, and evaluation rebuilds from it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
pub use crate::problem::ProblemSection;
use crate::problem::{Multipliers, ProblemSpec};
use crate::safety::FilterOptions;
use crate::value_fn::ValueFnConfig;

/// The shipped corridor config, embedded so that `neural-oc train` works from any directory.
pub const DEFAULT_CONFIG: &str = include_str!("../configs/corridor.toml");
/// The name the embedded default runs under.
pub const DEFAULT_CONFIG_NAME: &str = "corridor";

/// A whole run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub problem: ProblemSection,
    pub model: ModelSection,
    pub train: TrainSection,
    /// `[safety_filter]`: the settings of the safety filter that `eval`, `plot`, `compare`,
    /// the certify phase's filtered check and the Python controller put on this run's
    /// feedback law ([`FilterOptions`]; every key optional).
    #[serde(default, skip_serializing_if = "FilterOptions::is_default")]
    pub safety_filter: FilterOptions,
}

/// `[model]`: the shape of Φ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// Width m.
    pub width: usize,
    /// ResNet depth n_th (≥ 2).
    #[serde(default = "defaults::depth")]
    pub depth: usize,
    /// Where Φ starts ([`ModelInit`]).
    #[serde(default, skip_serializing_if = "ModelInit::is_reference")]
    pub init: ModelInit,
}

/// `[model] init`: where training starts from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelInit {
    /// The reference's initialisation (SPEC §1): Φ's gradient starts near 0, the agents at rest.
    #[default]
    Reference,
    /// The reference's initialisation with the linear term b set so that Φ's feedback starts as
    /// the straight line from x₀ to the target at constant speed: bₓ = R (x₀ − y),
    /// b_t = ½ (x₀ − y)ᵀ R (x₀ − y) (zero HJB residual for that line away from obstacles). For
    /// ż = u only (point agents); it spares a large swarm the thousands of iterations the
    /// network takes to build up the speed of a long crossing.
    Straight,
}

impl ModelInit {
    fn is_reference(&self) -> bool {
        *self == ModelInit::Reference
    }
}

/// `[train]`: the schedule of SPEC §4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    pub iters: usize,
    pub n_train: usize,
    /// RK4 steps in training.
    pub nt: usize,
    /// RK4 steps in validation.
    pub nt_val: usize,
    pub lr: f64,
    #[serde(default = "defaults::lr_decay")]
    pub lr_decay: f64,
    /// Iterations between learning-rate decays.
    pub lr_freq: usize,
    /// Reset to the best validated parameters at each decay (the reference means to; see SPEC §4).
    #[serde(default = "defaults::yes")]
    pub reset_to_best: bool,
    /// Iterations between redraws of the training batch.
    pub sample_freq: usize,
    /// Iterations between validations.
    pub val_freq: usize,
    /// Iterations between log lines.
    #[serde(default = "defaults::log_freq")]
    pub log_freq: usize,
    /// Iterations between checkpoints (one is always written at the end).
    #[serde(default = "defaults::checkpoint_freq")]
    pub checkpoint_freq: usize,
    #[serde(default)]
    pub weight_decay: f64,
    #[serde(default)]
    pub seed: u64,
    /// Training that ends certified: after the schedule, the collision certificate of the best
    /// parameters and, where it fails, rounds of training with raised multipliers
    /// ([`crate::train::certify`]). `certify = false` turns it off.
    #[serde(default)]
    pub certify: Certify,
    /// Optional switch of all six multipliers at an iteration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch: Option<SwitchSection>,
    /// Optional last phase with a larger batch and a fixed learning rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<RefineSection>,
}

impl TrainSection {
    /// The `[train.refine]` phase if iteration `iteration` (1-based) is in it.
    pub fn refine_at(&self, iteration: usize) -> Option<&RefineSection> {
        self.refine.as_ref().filter(|r| iteration >= r.iter)
    }

    /// The training batch size at iteration `iteration`.
    pub fn batch_size_at(&self, iteration: usize) -> usize {
        self.refine_at(iteration)
            .and_then(|r| r.n_train)
            .unwrap_or(self.n_train)
    }

    /// The largest training batch of the run (what memory must hold).
    pub fn largest_batch(&self) -> usize {
        self.refine
            .as_ref()
            .and_then(|r| r.n_train)
            .map_or(self.n_train, |n| n.max(self.n_train))
    }
}

/// `[train.switch]`: from iteration `iter` on, train with these multipliers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwitchSection {
    pub iter: usize,
    #[serde(deserialize_with = "crate::problem::multipliers::three")]
    pub alpha: [f32; 3],
    #[serde(deserialize_with = "crate::problem::multipliers::three")]
    pub beta: [f32; 3],
}

/// `[train.refine]`: from iteration `iter` on, train on batches of `n_train` samples (default:
/// `[train]`'s) at the fixed learning rate `lr` (default: the schedule's), without further decays
/// or resets to the best parameters. The validation set stays the one drawn at the start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefineSection {
    pub iter: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_train: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
}

/// `[train] certify`: `false`, `true` (the defaults) or a table of [`CertifySection`]'s keys.
/// On by default; it acts only for scenarios with hard obstacles or an interaction term.
#[derive(Debug, Clone, PartialEq)]
pub enum Certify {
    Off,
    On(CertifySection),
}

impl Default for Certify {
    fn default() -> Self {
        Certify::On(CertifySection::default())
    }
}

impl Certify {
    /// The settings, when on.
    pub fn settings(&self) -> Option<&CertifySection> {
        match self {
            Certify::Off => None,
            Certify::On(s) => Some(s),
        }
    }
}

impl Serialize for Certify {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            Certify::Off => s.serialize_bool(false),
            Certify::On(c) => c.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Certify {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Either;
        impl<'de> serde::de::Visitor<'de> for Either {
            type Value = Certify;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "true, false or a table of rounds, iters, factor, margin, starts, lr \
                     (`certify = { rounds = 3 }`)",
                )
            }
            fn visit_bool<E: serde::de::Error>(self, on: bool) -> std::result::Result<Certify, E> {
                Ok(if on { Certify::default() } else { Certify::Off })
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> std::result::Result<Certify, A::Error> {
                CertifySection::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(Certify::On)
            }
        }
        d.deserialize_any(Either)
    }
}

/// The certify phase's settings (README, "Training that ends certified").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CertifySection {
    /// The most rounds of training after the schedule (0: only certify and report).
    #[serde(default = "defaults::certify_rounds")]
    pub rounds: usize,
    /// Iterations per round (default ⌈iters / (2 · rounds)⌉, so that all rounds together
    /// add at most half the schedule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iters: Option<usize>,
    /// What a round multiplies the violated terms' multipliers by (α₂ for obstacles, α₃ for
    /// pairs), > 1.
    #[serde(default = "defaults::certify_factor")]
    pub factor: f64,
    /// The safety margin: certified when min pair distance / 2r ≥ 1 + margin (and no agent's
    /// centre enters a hard obstacle).
    #[serde(default = "defaults::certify_margin")]
    pub margin: f64,
    /// How many of the validation starts (the first ones) are certified besides x₀ (default
    /// 100, or all of them when `n_train`, the size of the validation set, is smaller).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<usize>,
    /// The learning rate of the rounds (default: the rate of the schedule's last iteration,
    /// `[train.refine]`'s where that phase holds it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
    /// RK4 steps of the rounds' training rollouts (default: the schedule's `nt`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nt: Option<usize>,
    /// The fraction of each round's training batch given to hard starts: the starts of a
    /// fresh pool of draws from ρ₀ (four batches' worth) whose certificates under the
    /// parameters being certified are worst. 0 trains the rounds on plain batches.
    #[serde(default = "defaults::certify_hard")]
    pub hard: f64,
    /// The phase gives up, not certified, after this many rounds in a row that did not bring
    /// the certificate closer to passing ([`crate::train::certify::Progress`]); 0: it trains
    /// all `rounds`.
    #[serde(default = "defaults::certify_patience")]
    pub patience: usize,
}

impl Default for CertifySection {
    fn default() -> Self {
        CertifySection {
            rounds: defaults::certify_rounds(),
            iters: None,
            factor: defaults::certify_factor(),
            margin: defaults::certify_margin(),
            starts: None,
            lr: None,
            nt: None,
            hard: defaults::certify_hard(),
            patience: defaults::certify_patience(),
        }
    }
}

impl CertifySection {
    /// The iterations of one round after a schedule of `schedule_iters`.
    pub fn round_iters(&self, schedule_iters: usize) -> usize {
        self.iters
            .unwrap_or_else(|| schedule_iters.div_ceil(2 * self.rounds.max(1)).max(1))
    }

    /// How many validation starts are certified, of a validation set of `n_val`.
    pub fn starts_of(&self, n_val: usize) -> usize {
        self.starts
            .unwrap_or_else(|| defaults::certify_starts().min(n_val))
    }
}

mod defaults {
    pub fn certify_rounds() -> usize {
        6
    }
    pub fn certify_hard() -> f64 {
        0.25
    }
    pub fn certify_patience() -> usize {
        2
    }
    pub fn certify_factor() -> f64 {
        3.0
    }
    pub fn certify_margin() -> f64 {
        0.01
    }
    pub fn certify_starts() -> usize {
        100
    }
    pub fn depth() -> usize {
        2
    }
    pub fn lr_decay() -> f64 {
        0.1
    }
    pub fn yes() -> bool {
        true
    }
    pub fn log_freq() -> usize {
        25
    }
    pub fn checkpoint_freq() -> usize {
        100
    }
}

impl RunConfig {
    /// Reads, resolves and checks the config at `path`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = crate::input::read_text_capped(path, "a config", crate::input::MAX_TEXT_BYTES)?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses, resolves and checks TOML `text`; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let mut config: RunConfig = toml::from_str(text).map_err(|e| Error::Config {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.resolve(origin)?;
        Ok(config)
    }

    /// The embedded default (the corridor).
    pub fn default_corridor() -> Self {
        Self::from_toml(DEFAULT_CONFIG, "<embedded configs/corridor.toml>")
            .expect("the embedded default config is valid")
    }

    /// The config as TOML, every default written out.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config serialises")
    }

    /// Fills in the problem's default multipliers and checks every value's range.
    pub fn resolve(&mut self, origin: &str) -> Result<()> {
        let key_error = |key: &str, message: String| Error::ConfigKey {
            path: origin.to_string(),
            key: key.to_string(),
            message,
        };
        self.problem
            .resolve()
            .map_err(|(key, message)| key_error(&format!("problem.{key}"), message))?;

        self.safety_filter
            .check()
            .map_err(|(key, message)| key_error(&format!("safety_filter.{key}"), message))?;
        let t = &self.train;
        let positive = [
            ("model.width", self.model.width),
            ("train.iters", t.iters),
            ("train.n_train", t.n_train),
            ("train.nt", t.nt),
            ("train.nt_val", t.nt_val),
            ("train.lr_freq", t.lr_freq),
            ("train.sample_freq", t.sample_freq),
            ("train.val_freq", t.val_freq),
            ("train.log_freq", t.log_freq),
            ("train.checkpoint_freq", t.checkpoint_freq),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(key_error(key, "must be a whole number ≥ 1, got 0".into()));
            }
        }
        if self.model.depth < 2 {
            return Err(key_error(
                "model.depth",
                format!("must be ≥ 2 (n_th), got {}", self.model.depth),
            ));
        }
        if !(t.lr.is_finite() && t.lr > 0.0) {
            return Err(key_error("train.lr", format!("must be > 0, got {}", t.lr)));
        }
        if !(t.lr_decay.is_finite() && t.lr_decay > 0.0 && t.lr_decay <= 1.0) {
            return Err(key_error(
                "train.lr_decay",
                format!("must be in (0, 1], got {}", t.lr_decay),
            ));
        }
        if !(t.weight_decay.is_finite() && t.weight_decay >= 0.0) {
            return Err(key_error(
                "train.weight_decay",
                format!("must be ≥ 0, got {}", t.weight_decay),
            ));
        }
        let check_multipliers = |key: &str, v: [f32; 3]| {
            if v.iter().all(|x| x.is_finite() && *x >= 0.0) {
                Ok(())
            } else {
                Err(key_error(
                    key,
                    format!("must be three numbers ≥ 0, got {v:?}"),
                ))
            }
        };
        if let Some(s) = &t.switch {
            check_multipliers("train.switch.alpha", s.alpha)?;
            check_multipliers("train.switch.beta", s.beta)?;
            if s.iter == 0 {
                return Err(key_error("train.switch.iter", "must be ≥ 1, got 0".into()));
            }
        }
        if let Some(r) = &t.refine {
            if r.iter == 0 {
                return Err(key_error("train.refine.iter", "must be ≥ 1, got 0".into()));
            }
            if r.n_train == Some(0) {
                return Err(key_error(
                    "train.refine.n_train",
                    "must be a whole number ≥ 1, got 0".into(),
                ));
            }
            if let Some(lr) = r.lr
                && !(lr.is_finite() && lr > 0.0)
            {
                return Err(key_error(
                    "train.refine.lr",
                    format!("must be > 0, got {lr}"),
                ));
            }
            if r.n_train.is_none() && r.lr.is_none() {
                return Err(key_error(
                    "train.refine",
                    "changes nothing: give n_train, lr or both".into(),
                ));
            }
        }
        if let Certify::On(c) = &t.certify {
            if c.iters == Some(0) {
                return Err(key_error(
                    "train.certify.iters",
                    "must be a whole number ≥ 1, got 0".into(),
                ));
            }
            if !(c.factor.is_finite() && c.factor > 1.0) {
                return Err(key_error(
                    "train.certify.factor",
                    format!("must be a number > 1, got {}", c.factor),
                ));
            }
            if !(c.margin.is_finite() && (0.0..1.0).contains(&c.margin)) {
                return Err(key_error(
                    "train.certify.margin",
                    format!("must be in [0, 1), got {}", c.margin),
                ));
            }
            if let Some(starts) = c.starts
                && starts > t.n_train
            {
                return Err(key_error(
                    "train.certify.starts",
                    format!(
                        "must be at most train.n_train = {} (the validation set's size), got {}",
                        t.n_train, starts
                    ),
                ));
            }
            if let Some(lr) = c.lr
                && !(lr.is_finite() && lr > 0.0)
            {
                return Err(key_error(
                    "train.certify.lr",
                    format!("must be > 0, got {lr}"),
                ));
            }
            if c.nt == Some(0) {
                return Err(key_error(
                    "train.certify.nt",
                    "must be a whole number ≥ 1, got 0".into(),
                ));
            }
            if !(c.hard.is_finite() && (0.0..1.0).contains(&c.hard)) {
                return Err(key_error(
                    "train.certify.hard",
                    format!(
                        "must be in [0, 1) (a fraction of the batch), got {}",
                        c.hard
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The problem spec (every key resolved).
    pub fn problem_spec(&self) -> ProblemSpec {
        self.problem.clone()
    }

    /// The multipliers in force at iteration `iteration` (1-based): the `[train.switch]` ones
    /// from its iteration on, else those of `[problem]`.
    pub fn multipliers_at(&self, iteration: usize) -> Multipliers {
        match &self.train.switch {
            Some(s) if iteration >= s.iter => Multipliers {
                alpha: s.alpha,
                beta: s.beta,
            },
            _ => self.problem.multipliers(),
        }
    }

    /// The shape of Φ for a problem of dimension `d`.
    pub fn value_fn_config(&self, d: usize) -> ValueFnConfig {
        ValueFnConfig {
            d,
            m: self.model.width,
            n_th: self.model.depth,
        }
    }
}
