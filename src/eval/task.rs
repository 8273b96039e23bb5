//! The resolved inputs of an evaluation: a case (a plant with its sweep parameters and task
//! settings) and the tasks run on it, as the problem files and the command line resolve them.

use crate::controller::Controller;
use crate::design::optimal::DesignSpec;
use crate::design::rules::{Rule, TuneOptions};
use crate::model::Plant;
use serde::{Deserialize, Serialize};

/// One case of a problem: a plant with its parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Case {
    pub id: String,
    pub expression: String,
    /// Sweep parameters (axis name or catalogue parameter) and their values.
    pub params: Vec<(String, f64)>,
    /// Task-setting sweep values of this case (axis name, value), in the file's axis order.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub settings: Vec<(String, SettingValue)>,
    /// The plant's part of the id (the id without the task-setting fragments).
    pub plant_id: String,
    #[serde(skip)]
    pub plant: Plant,
    /// Index into `Problem::variants` (the studio's): the tasks resolved with this case's settings.
    #[serde(skip)]
    pub variant: usize,
}

/// The value of a task-setting sweep axis: a number or a word.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SettingValue {
    Num(f64),
    Text(String),
}

impl SettingValue {
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            SettingValue::Num(x) => Some(*x),
            SettingValue::Text(_) => None,
        }
    }
    /// The value as written in tables (numbers rounded to 12 significant digits).
    pub fn text(&self) -> String {
        match self {
            SettingValue::Num(x) => format!("{}", crate::controller::round_sig(*x)),
            SettingValue::Text(s) => s.clone(),
        }
    }
    /// The fragment of a case id: `noise=0.02` for numbers (to `digits` significant digits),
    /// the word itself for words.
    pub(crate) fn id_fragment(&self, name: &str, digits: usize) -> String {
        match self {
            SettingValue::Num(x) => format!("{name}={}", id_num(*x, digits)),
            SettingValue::Text(s) => s
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                        c.to_ascii_lowercase()
                    } else {
                        '-'
                    }
                })
                .collect(),
        }
    }
}

/// A resolved task.
#[derive(Clone, Debug, PartialEq)]
pub enum Task {
    /// Analyse the plant, and the loop with each controller.
    Analyze {
        controllers: Vec<(String, Controller)>,
    },
    Tune {
        rules: Vec<Rule>,
        options: TuneOptions,
    },
    Design {
        label: String,
        spec: DesignSpec,
    },
    /// Compare fixed controllers.
    Simulate {
        controllers: Vec<(String, Controller)>,
    },
    /// A simulated relay experiment on each plant, then identification from its record.
    Identify(IdentifyTask),
    /// A task run only on the cases whose id matches one of the patterns (`*` wildcards).
    Only {
        cases: Vec<String>,
        task: Box<Task>,
    },
}

/// A relay experiment and the identification settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IdentifyTask {
    pub relay: crate::sim::relay::Relay,
    pub integrator: bool,
    /// Test length (s); default 20 relay periods (estimated from the ultimate point).
    pub duration: Option<f64>,
    /// Sampling period (s); default about P/400, a whole fraction of the delay.
    pub dt: Option<f64>,
    pub noise: f64,
    pub seed: u64,
    pub load: Option<crate::sim::relay::Load>,
    pub settings: crate::ident::IdentSettings,
    /// `order = "plant"`: fit the true plant's order (studies of the identification accuracy).
    pub order_from_plant: bool,
}

impl Task {
    /// The task itself, through a case filter.
    pub fn inner(&self) -> &Task {
        match self {
            Task::Only { task, .. } => task.inner(),
            t => t,
        }
    }
    pub(crate) fn inner_mut(&mut self) -> &mut Task {
        match self {
            Task::Only { task, .. } => task.inner_mut(),
            t => t,
        }
    }
}

/// `*` matches any run of characters; everything else matches itself.
pub fn id_matches(pattern: &str, id: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == id;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !id.starts_with(first) || id.len() < first.len() + last.len() || !id.ends_with(last) {
        return false;
    }
    let mut rest = &id[first.len()..id.len() - last.len()];
    for mid in &parts[1..parts.len() - 1] {
        match rest.find(mid) {
            Some(i) => rest = &rest[i + mid.len()..],
            None => return false,
        }
    }
    true
}

/// A case-id number: `x` rounded to `digits` significant digits, written as the shortest
/// decimal of the rounded value: `id_num(0.177827941004, 4) == "0.1778"`, `id_num(-1.0, 4) ==
/// "-1"`. Safe in file names.
pub fn id_num(x: f64, digits: usize) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{}", if x == 0.0 { 0.0 } else { x });
    }
    let r: f64 = format!("{x:.*e}", digits.clamp(1, 17) - 1)
        .parse()
        .unwrap_or(x);
    format!("{r}")
}
