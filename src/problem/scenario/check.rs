//! Resolving a `[problem]` section (filling in a shipped scenario's keys, or a new scenario's
//! defaults) and checking it, so that bad input is an error naming the key and nothing starts.

use std::sync::Arc;

use super::super::Mode;
use super::super::interaction::InteractionSpec;
use super::super::obstacles::Obstacle;
use super::{AgentKind, FirstBatch, LQ, ProblemSection, builtin, problem_names};

/// A key under `problem.` and what is wrong with it.
type KeyError = (String, String);

fn err<T>(key: &str, message: impl Into<String>) -> Result<T, KeyError> {
    Err((key.to_string(), message.into()))
}

/// The largest state dimension of the LQ oracle.
const MAX_LQ_DIM: usize = 10_000;

pub(super) fn resolve(s: &mut ProblemSection) -> Result<(), KeyError> {
    if s.name == LQ {
        return resolve_lq(s);
    }
    if s.dim.is_some() {
        return err(
            "dim",
            "only `lq` takes `dim`; a scenario's dimension comes from its agents",
        );
    }
    if let Some(base) = builtin::find(&s.name) {
        fill(s, base);
    } else if s.agents.is_none() {
        return err(
            "name",
            format!(
                "`{}` is not a shipped problem (shipped: {}); a new scenario must describe \
                 itself: give at least agent_dim, radius, initial_std, alpha, beta and \
                 [problem.agents] (see README, \"Pose your own problem\")",
                s.name,
                problem_names().join(", ")
            ),
        );
    } else {
        for (key, missing) in [
            ("agent_dim", s.agent_dim.is_none()),
            ("radius", s.radius.is_none()),
            ("initial_std", s.initial_std.is_none()),
            ("alpha", s.alpha.is_none()),
            ("beta", s.beta.is_none()),
        ] {
            if missing {
                return err(
                    key,
                    format!("missing: the new scenario `{}` needs it", s.name),
                );
            }
        }
        s.first_batch.get_or_insert(FirstBatch::AroundStart);
        s.obstacles.get_or_insert_with(Vec::new);
        s.shocks.get_or_insert_with(Vec::new);
    }
    check(s)
}

/// Takes every key `s` leaves out from the shipped scenario `base`.
fn fill(s: &mut ProblemSection, base: ProblemSection) {
    s.name = base.name;
    s.alpha = s.alpha.or(base.alpha);
    s.beta = s.beta.or(base.beta);
    s.description = s.description.take().or(base.description);
    s.reference_name = s.reference_name.take().or(base.reference_name);
    s.agent_dim = s.agent_dim.or(base.agent_dim);
    s.agent_kind = s.agent_kind.or(base.agent_kind);
    s.radius = s.radius.or(base.radius);
    s.initial_std = s.initial_std.or(base.initial_std);
    s.first_batch = s.first_batch.or(base.first_batch);
    s.agents = s.agents.take().or(base.agents);
    s.obstacles = s.obstacles.take().or(base.obstacles);
    s.interaction = s.interaction.or(base.interaction);
    s.shocks = s.shocks.take().or(base.shocks);
    s.dynamics = s.dynamics.take().or(base.dynamics);
}

fn resolve_lq(s: &mut ProblemSection) -> Result<(), KeyError> {
    let scenario_keys = [
        ("agent_dim", s.agent_dim.is_some()),
        ("agent_kind", s.agent_kind.is_some()),
        ("radius", s.radius.is_some()),
        ("initial_std", s.initial_std.is_some()),
        ("first_batch", s.first_batch.is_some()),
        ("agents", s.agents.is_some()),
        ("obstacles", s.obstacles.is_some()),
        ("interaction", s.interaction.is_some()),
        ("shocks", s.shocks.is_some()),
        ("reference_name", s.reference_name.is_some()),
        ("dynamics", s.dynamics.is_some()),
    ];
    if let Some((key, _)) = scenario_keys.iter().find(|(_, given)| *given) {
        return err(
            key,
            "`lq` is the linear-quadratic test oracle; it takes only alpha, beta and dim",
        );
    }
    s.alpha.get_or_insert([10.0, 0.0, 0.0]);
    s.beta.get_or_insert([0.1, 0.1, 0.1]);
    let dim = *s.dim.get_or_insert(2);
    if dim == 0 || dim > MAX_LQ_DIM {
        return err(
            "dim",
            format!("must be between 1 and {MAX_LQ_DIM}, got {dim}"),
        );
    }
    check_multipliers(s)
}

fn check_multipliers(s: &ProblemSection) -> Result<(), KeyError> {
    for (key, v) in [("alpha", s.alpha), ("beta", s.beta)] {
        let v = v.unwrap_or_default();
        if !v.iter().all(|x| x.is_finite() && *x >= 0.0) {
            return err(key, format!("must be three finite numbers ≥ 0, got {v:?}"));
        }
    }
    Ok(())
}

fn positive(key: &str, v: Option<f32>) -> Result<f32, KeyError> {
    match v {
        Some(v) if v.is_finite() && v > 0.0 => Ok(v),
        Some(v) => err(key, format!("must be finite and > 0, got {v}")),
        None => err(key, "missing"),
    }
}

/// Checks a filled-in scenario section.
fn check(s: &mut ProblemSection) -> Result<(), KeyError> {
    check_multipliers(s)?;
    let dim = s.agent_dim.unwrap_or(0);
    if !(dim == 2 || dim == 3) {
        return err("agent_dim", format!("must be 2 or 3, got {dim}"));
    }
    if s.dynamics.is_some() {
        match s.agent_kind.get_or_insert(AgentKind::Custom) {
            AgentKind::Custom => {}
            other => {
                return err(
                    "agent_kind",
                    format!(
                        "is {other:?}, but [problem.dynamics] is given: its agents are \"custom\" \
                         (leave agent_kind out, or remove [problem.dynamics])"
                    ),
                );
            }
        }
    }
    let kind = s.agent_kind.unwrap_or_default();
    let system = match (&s.dynamics, kind) {
        (None, AgentKind::Custom) => {
            return err(
                "dynamics",
                "missing: agent_kind = \"custom\" needs a [problem.dynamics] table",
            );
        }
        (Some(d), _) => {
            let system = d.build(1).map_err(|(k, m)| (join("dynamics", &k), m))?;
            if d.state.len() < dim {
                return err(
                    "dynamics.state",
                    format!(
                        "has {} entries; the first agent_dim = {dim} are the position",
                        d.state.len()
                    ),
                );
            }
            Some(system)
        }
        (None, _) => None,
    };
    let stride = kind.stride(dim, s.dynamics.as_ref());
    if kind == AgentKind::Quadcopter && dim != 3 {
        return err(
            "agent_dim",
            format!(
                "a quadcopter's position has 3 coordinates; agent_kind = \"quadcopter\" needs agent_dim = 3, got {dim}"
            ),
        );
    }
    let radius = positive("radius", s.radius)?;
    positive("initial_std", s.initial_std)?;
    let agents = s
        .agents
        .as_ref()
        .ok_or_else(|| ("agents".to_string(), "missing".to_string()))?;
    let (starts, targets) = agents
        .expand_states(dim, stride)
        .map_err(|(k, m)| (join("agents", &k), m))?;
    if let Some(system) = &system {
        for (what, points) in [("starts", &starts), ("targets", &targets)] {
            for (i, p) in points.iter().enumerate() {
                let mut x = vec![0.0; stride];
                x[..p.len()].copy_from_slice(p);
                if let Some((key, value)) = system.first_non_finite(0.0, &x) {
                    return err(
                        &join("dynamics", &key),
                        format!(
                            "is {value} at agents.{what}[{i}] (the agent's state {x:?} at t = 0): \
                             every expression must be finite there"
                        ),
                    );
                }
            }
        }
    }
    let n = starts.len();
    if n >= 2 {
        s.interaction.get_or_insert_with(InteractionSpec::default);
    } else if s.interaction.is_some() {
        return err(
            "interaction",
            "a single agent has no interaction term; remove the table",
        );
    }
    if let Some(i) = &s.interaction {
        for (key, v) in [
            ("interaction.train_cutoff", i.train_cutoff),
            ("interaction.eval_cutoff", i.eval_cutoff),
        ] {
            positive(key, Some(v))?;
        }
    }

    let mut built: Vec<(usize, &'static str, Arc<dyn Obstacle>)> = Vec::new();
    for (j, o) in s.obstacles.iter().flatten().enumerate() {
        o.check(dim)
            .map_err(|(k, m)| (join(&format!("obstacles[{j}]"), &k), m))?;
        built.push((j, o.kind(), o.build(dim, radius)));
    }
    for (what, points) in [("starts", &starts), ("targets", &targets)] {
        for (i, p) in points.iter().enumerate() {
            for (j, kind, o) in &built {
                if o.agent_value(&p[..dim], None, Mode::Eval) > 0.0 && !o.hard_regions().is_empty()
                {
                    return err(
                        &format!("agents.{what}[{i}]"),
                        format!(
                            "{p:?} lies inside obstacles[{j}] ({kind}); every start and target \
                             must be outside the hard obstacles"
                        ),
                    );
                }
            }
        }
    }
    for i in 0..n {
        for j in i + 1..n {
            let d = distance(&starts[i][..dim], &starts[j][..dim]);
            if d < 2.0 * radius {
                return err(
                    &format!("agents.starts[{j}]"),
                    format!(
                        "{:?} is {d:.4} from starts[{i}] {:?}, closer than 2r = {}: the agents \
                         would overlap at the start",
                        starts[j],
                        starts[i],
                        2.0 * radius
                    ),
                );
            }
        }
    }
    let d = n * stride;
    let shocks = s.shocks.as_deref().unwrap_or_default();
    for (k, shock) in shocks.iter().enumerate() {
        let key = format!("shocks[{k}]");
        // A shock's name labels its row of the `compare` table and names its figures.
        if let Some(j) = shocks[..k]
            .iter()
            .position(|other| other.name == shock.name)
        {
            return err(
                &format!("{key}.name"),
                format!(
                    "`{}` is already the name of shocks[{j}]; each shock needs a name of its own",
                    shock.name
                ),
            );
        }
        if !(shock.time.is_finite() && shock.time > 0.0 && shock.time < 1.0) {
            return err(
                &format!("{key}.time"),
                format!("must be in (0, 1), got {}", shock.time),
            );
        }
        if shock.xi.len() != d {
            return err(
                &format!("{key}.xi"),
                format!("has {} entries; the state has d = {d}", shock.xi.len()),
            );
        }
        if shock.xi.iter().any(|v| !v.is_finite()) {
            return err(&format!("{key}.xi"), "must be finite numbers");
        }
    }
    Ok(())
}

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

fn join(prefix: &str, key: &str) -> String {
    if key.is_empty() {
        prefix.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}
