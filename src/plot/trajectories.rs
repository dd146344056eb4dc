//! Saved trajectories, the JSON files figures are drawn from (plots read saved results; they
//! never train).
//!
//! Two shapes are read:
//! - one trajectory: `{"times": [t_0, …], "states": [[z_1, …, z_d], …]}`;
//! - the list `compare --out DIR` writes to `DIR/trajectories.json`:
//!   `[{"scenario", "method", "times", "states", "shock"}, …]` (also as
//!   `{"problem", "trajectories": [...]}`, compare's own shape), with `method` `"NN"` or
//!   `"baseline"` and optional `l_plus_G` and `problem` (a record without one takes the
//!   file's, else `corridor`).
//!
//! `shock` is `null` or `{"time": t_s, "xi": [ξ_1, …, ξ_d]}` (also the CLI's text
//! `"t_s:ξ_1,…,ξ_d"`). A trajectory through a shock lists both legs, the shock time twice: the
//! state before the jump, then the state after it. A trajectory that starts at t_s (the
//! baseline's re-solve) holds only the leg after the shock.

use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};

use super::scene::{Scene, ShockArrow, Track};
use crate::error::{Error, Result};

/// A shock as saved: at `time` the state jumps by `xi`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShockRecord {
    pub time: f64,
    pub xi: Vec<f64>,
}

/// One saved trajectory (one row of `trajectories.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    #[serde(default)]
    pub scenario: String,
    /// `NN` or `baseline`.
    #[serde(default)]
    pub method: String,
    pub times: Vec<f64>,
    pub states: Vec<Vec<f64>>,
    #[serde(default, deserialize_with = "lenient_shock")]
    pub shock: Option<ShockRecord>,
    #[serde(rename = "l_plus_G", default, skip_serializing_if = "Option::is_none")]
    pub l_plus_g: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
}

impl TrajectoryRecord {
    pub fn is_baseline(&self) -> bool {
        self.method.eq_ignore_ascii_case("baseline")
    }

    pub fn track(&self) -> Track {
        Track {
            times: self.times.clone(),
            states: self.states.clone(),
        }
    }
}

/// `null`, `{"time" | "t": t_s, "xi": […]}` or `"t_s:ξ_1,…"`.
fn lenient_shock<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<ShockRecord>, D::Error> {
    use serde::de::Error as _;
    let value = serde_json::Value::deserialize(d)?;
    match &value {
        serde_json::Value::Null => Ok(None),
        serde_json::Value::String(text) => {
            let (t, xi) = text
                .split_once(':')
                .ok_or_else(|| D::Error::custom(format!("shock `{text}`: expected t:ξ1,…")))?;
            let time = t.trim().parse().map_err(D::Error::custom)?;
            let xi = xi
                .split(',')
                .map(|v| v.trim().parse::<f64>())
                .collect::<std::result::Result<Vec<_>, _>>()
                .map_err(D::Error::custom)?;
            Ok(Some(ShockRecord { time, xi }))
        }
        serde_json::Value::Object(map) => {
            let time = map
                .get("time")
                .or_else(|| map.get("t"))
                .and_then(|v| v.as_f64())
                .ok_or_else(|| D::Error::custom("shock: no numeric `time`"))?;
            let xi = map
                .get("xi")
                .and_then(|v| v.as_array())
                .ok_or_else(|| D::Error::custom("shock: no array `xi`"))?
                .iter()
                .map(|v| {
                    v.as_f64()
                        .ok_or_else(|| D::Error::custom("shock: `xi` not numbers"))
                })
                .collect::<std::result::Result<Vec<_>, _>>()?;
            Ok(Some(ShockRecord { time, xi }))
        }
        other => Err(D::Error::custom(format!("shock: unexpected {other}"))),
    }
}

#[derive(Deserialize)]
#[serde(untagged)]
enum AnyShape {
    List(Vec<TrajectoryRecord>),
    Wrapped {
        trajectories: Vec<TrajectoryRecord>,
        /// The problem of every record that names none (`compare --out` writes it here).
        #[serde(default)]
        problem: Option<String>,
    },
    One(TrajectoryRecord),
}

/// Reads a trajectory file in either shape; a single trajectory comes back as one record with
/// empty scenario and method.
pub fn read_trajectories(path: &Path) -> Result<Vec<TrajectoryRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let shape: AnyShape = serde_json::from_str(&text).map_err(|e| {
        Error::Invalid(format!(
            "{}: not a trajectory file ({{\"times\", \"states\"}} or a list of \
             {{\"scenario\", \"method\", \"times\", \"states\", \"shock\"}}): {e}",
            path.display()
        ))
    })?;
    let records = match shape {
        AnyShape::List(v) => v,
        AnyShape::Wrapped {
            trajectories,
            problem,
        } => trajectories
            .into_iter()
            .map(|r| TrajectoryRecord {
                problem: r.problem.or_else(|| problem.clone()),
                ..r
            })
            .collect(),
        AnyShape::One(r) => vec![r],
    };
    if records.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no trajectories",
            path.display()
        )));
    }
    Ok(records)
}

/// Writes records as the list shape, atomically.
pub fn write_trajectories(path: &Path, records: &[TrajectoryRecord]) -> Result<()> {
    let json = serde_json::to_string_pretty(records).expect("trajectories serialise");
    crate::train::checkpoint::write_atomic(path, json.as_bytes())
}

/// Adds a saved trajectory to `scene`: its legs to the network's or the baseline's tracks, and
/// its shock as arrows (unless an equal arrow is already there). `what` names it in errors.
pub fn add_record(scene: &mut Scene, record: &TrajectoryRecord, what: &str) -> Result<()> {
    let d = scene.targets.len();
    let track = record.track();
    track.check(d, what)?;
    let xi = record.shock.as_ref().map(|s| s.xi.clone());
    if let Some(xi) = &xi
        && xi.len() != d
    {
        return Err(Error::Dimension {
            what: format!("{what}: shock ξ"),
            expected: d,
            found: xi.len(),
        });
    }
    let legs = track.legs(xi.as_deref());
    let mut arrows = Vec::new();
    for pair in legs.windows(2) {
        arrows.push(ShockArrow {
            time: pair[0].times[pair[0].times.len() - 1],
            from: pair[0].last().to_vec(),
            to: pair[1].first().to_vec(),
        });
    }
    if let (Some(shock), true) = (&record.shock, legs.len() == 1) {
        // Only the leg after the shock: the arrow ends at its first state.
        let first = legs[0].first();
        if legs[0].times[0] > 1e-9 {
            arrows.push(ShockArrow {
                time: shock.time,
                from: first.iter().zip(&shock.xi).map(|(z, x)| z - x).collect(),
                to: first.to_vec(),
            });
        }
    }
    for arrow in arrows {
        let same = |a: &ShockArrow| {
            a.from
                .iter()
                .zip(&arrow.from)
                .chain(a.to.iter().zip(&arrow.to))
                .all(|(p, q)| (p - q).abs() < 1e-3)
        };
        if !scene.shocks.iter().any(same) {
            scene.shocks.push(arrow);
        }
    }
    if record.is_baseline() {
        scene.baseline.extend(legs);
    } else {
        scene.nn.extend(legs);
    }
    Ok(())
}
