//! Normalised tuning tables in the form of the tuning-rule literature: `K Kc`, `Ti/tau`, `Td/tau`
//! against `theta/tau` for FOPDT-type plants (`K Kc theta`, `Ti/theta`, `Td/theta` for
//! integrating plants, which have no tau), with GM, PM, Ms and the IAE of a unit load step
//! beside them. K, tau and theta are the case's [`NormModel`] (exact or the rules' half rule).
//! Long: one row per case and controller; wide: one row per case (sweep point), a column group
//! per rule or method. One table per model kind. Only arithmetic on the typed results here.

use crate::eval::{CaseResult, NormKind, NormModel, Row};

/// The normalised columns, in order: key (CSV), header for lag plants, header for integrating
/// plants. Wide tables show the first three and the last two ([`WIDE_COLS`]).
pub const COLS: [(&str, &str, &str); 7] = [
    ("k_kc", "K Kc", "K Kc theta"),
    ("ti_norm", "Ti/tau", "Ti/theta"),
    ("td_norm", "Td/tau", "Td/theta"),
    ("gm", "GM", "GM"),
    ("pm_deg", "PM (deg)", "PM (deg)"),
    ("ms", "Ms", "Ms"),
    ("iae_load", "IAE load", "IAE load"),
];

/// Indices into [`COLS`] of the wide tables' column groups.
pub const WIDE_COLS: [usize; 5] = [0, 1, 2, 5, 6];

/// One controller's normalised values: [`COLS`] in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub label: String,
    pub status: String,
    pub failed: bool,
    pub values: [Option<f64>; 7],
}

/// One case (sweep point) of a normalised table.
#[derive(Clone, Debug)]
pub struct NormCase<'a> {
    pub case: &'a CaseResult,
    pub model: &'a NormModel,
    /// `theta/tau` (none for integrating plants).
    pub ratio: Option<f64>,
    pub entries: Vec<Entry>,
}

/// A normalised table of the cases of one model kind.
#[derive(Clone, Debug)]
pub struct NormTable<'a> {
    pub kind: NormKind,
    /// Rules and methods in order of first appearance (the wide table's column groups).
    pub methods: Vec<String>,
    pub cases: Vec<NormCase<'a>>,
}

impl NormTable<'_> {
    /// The header of column `i` of [`COLS`] for this kind.
    pub fn header(&self, i: usize) -> &'static str {
        if self.kind == NormKind::Integrating {
            COLS[i].2
        } else {
            COLS[i].1
        }
    }

    /// A title naming the family and the normalisation.
    pub fn title(&self) -> &'static str {
        match self.kind {
            NormKind::Fopdt => "FOPDT K exp(-theta s)/(tau s + 1)",
            NormKind::Integrating => "integrating K exp(-theta s)/s",
            NormKind::UnstableFopdt => "unstable FOPDT K exp(-theta s)/(tau s - 1)",
        }
    }

    /// The entry of `method` at a case.
    pub fn entry<'e>(c: &'e NormCase, method: &str) -> Option<&'e Entry> {
        c.entries.iter().find(|e| e.label == method)
    }
}

fn entry(m: &NormModel, row: &Row) -> Entry {
    let scale = match m.kind {
        NormKind::Integrating => Some(m.theta),
        _ => m.tau,
    };
    let k_mul = match m.kind {
        NormKind::Integrating => m.k * m.theta,
        _ => m.k,
    };
    let div = |x: Option<f64>| match (x, scale) {
        (Some(v), Some(s)) if s > 0.0 => Some(v / s),
        _ => None,
    };
    Entry {
        label: row.label.clone(),
        status: row.status.clone(),
        failed: row.failed(),
        values: [
            row.kc.map(|kc| k_mul * kc),
            div(row.ti),
            div(row.td),
            row.gm_upper,
            row.pm_deg,
            row.ms,
            row.iae_load,
        ],
    }
}

/// The normalised tables of `results`: one per model kind, in order of first appearance; cases
/// without a model or without PID controllers are left out.
pub fn norm_tables(results: &[CaseResult]) -> Vec<NormTable<'_>> {
    let mut tables: Vec<NormTable> = Vec::new();
    for r in results {
        let Some(m) = &r.norm else { continue };
        let entries: Vec<Entry> = r
            .rows
            .iter()
            .filter(|x| x.kc.is_some() || (x.failed() && x.task != "identify"))
            .map(|x| entry(m, x))
            .collect();
        if entries.is_empty() {
            continue;
        }
        let t = match tables.iter().position(|t| t.kind == m.kind) {
            Some(i) => &mut tables[i],
            None => {
                tables.push(NormTable {
                    kind: m.kind,
                    methods: vec![],
                    cases: vec![],
                });
                tables.last_mut().expect("just pushed")
            }
        };
        for e in &entries {
            if !t.methods.contains(&e.label) {
                t.methods.push(e.label.clone());
            }
        }
        t.cases.push(NormCase {
            case: r,
            model: m,
            ratio: m.tau.map(|tau| m.theta / tau),
            entries,
        });
    }
    tables
}

/// `x` to 4 significant digits, without trailing zeros (`-` when missing).
pub fn sig4(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => {
            if v == 0.0 {
                return "0".into();
            }
            let a = v.abs();
            if !(1e-4..1e6).contains(&a) {
                let s = format!("{v:.3e}");
                let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
                let m = m.trim_end_matches('0').trim_end_matches('.');
                return format!("{m}e{e}");
            }
            let r: f64 = format!("{v:.3e}").parse().unwrap_or(v);
            let decimals = (3 - r.abs().log10().floor() as i32).max(0) as usize;
            let s = format!("{r:.decimals$}");
            if s.contains('.') {
                s.trim_end_matches('0').trim_end_matches('.').to_string()
            } else {
                s
            }
        }
        _ => "-".into(),
    }
}

/// The model columns of a case: K, tau, theta and theta/tau (lag plants) or K, theta.
pub fn model_headers(kind: NormKind) -> &'static [&'static str] {
    if kind == NormKind::Integrating {
        &["K", "theta (s)"]
    } else {
        &["K", "tau (s)", "theta (s)", "theta/tau"]
    }
}

/// The model cells of a case, matching [`model_headers`].
pub fn model_cells(c: &NormCase) -> Vec<Option<f64>> {
    let m = c.model;
    if m.kind == NormKind::Integrating {
        vec![Some(m.k), Some(m.theta)]
    } else {
        vec![Some(m.k), m.tau, Some(m.theta), c.ratio]
    }
}

/// Markdown: the long tables (one row per case and controller).
pub fn long_md(tables: &[NormTable]) -> String {
    let mut s = String::new();
    for t in tables {
        let mh = model_headers(t.kind);
        s.push_str(&format!("\n### {}\n\n", t.title()));
        let mut head: Vec<&str> = vec!["case"];
        head.extend(mh);
        head.push("controller");
        head.extend((0..COLS.len()).map(|i| t.header(i)));
        s.push_str(&format!(
            "| {} |\n|{}\n",
            head.join(" | "),
            "---|".repeat(head.len())
        ));
        for c in &t.cases {
            let model: Vec<String> = model_cells(c).into_iter().map(sig4).collect();
            for e in &c.entries {
                let label = if e.failed {
                    format!("{} **FAILED** {}", e.label, e.status)
                } else {
                    e.label.clone()
                };
                let vals: Vec<String> = e.values.iter().map(|v| sig4(*v)).collect();
                s.push_str(&format!(
                    "| {} | {} | {} | {} |\n",
                    c.case.id,
                    model.join(" | "),
                    label,
                    vals.join(" | ")
                ));
            }
        }
    }
    s
}

/// Markdown: the wide tables (one row per case, a column group per method).
pub fn wide_md(tables: &[NormTable]) -> String {
    let mut s = String::new();
    for t in tables {
        let mh = model_headers(t.kind);
        s.push_str(&format!("\n### {} (wide)\n\n", t.title()));
        let mut head: Vec<String> = vec!["case".into()];
        head.extend(mh.iter().map(|h| h.to_string()));
        for m in &t.methods {
            head.extend(WIDE_COLS.iter().map(|&i| format!("{m}: {}", t.header(i))));
        }
        s.push_str(&format!(
            "| {} |\n|{}\n",
            head.join(" | "),
            "---|".repeat(head.len())
        ));
        for c in &t.cases {
            let mut cells: Vec<String> = vec![c.case.id.clone()];
            cells.extend(model_cells(c).into_iter().map(sig4));
            for m in &t.methods {
                let e = NormTable::entry(c, m);
                for &i in &WIDE_COLS {
                    let v = sig4(e.and_then(|e| e.values[i]));
                    let failed = e.is_some_and(|e| e.failed);
                    cells.push(if failed { format!("**{v}**!") } else { v });
                }
            }
            s.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
    }
    s
}

/// `table-wide.csv`: one row per case, the model, then per method its status and every column
/// of [`COLS`] (`method:key`), at 12 significant digits. For integrating plants `tau` and
/// `theta_over_tau` are empty and `k_kc`, `ti_norm`, `td_norm` are K Kc theta, Ti/theta, Td/theta.
pub fn wide_csv(results: &[CaseResult], tables: &[NormTable]) -> String {
    let params = super::param_names(results);
    let mut methods: Vec<&String> = Vec::new();
    for t in tables {
        for m in &t.methods {
            if !methods.contains(&m) {
                methods.push(m);
            }
        }
    }
    let mut out = String::from("case_id");
    for n in &params {
        out.push(',');
        out.push_str(&super::csv_field(n));
    }
    out.push_str(",model_kind,model_method,k,tau,theta,theta_over_tau");
    for m in &methods {
        out.push_str(&format!(",{}", super::csv_field(&format!("{m}:status"))));
        for (key, _, _) in COLS {
            out.push_str(&format!(",{}", super::csv_field(&format!("{m}:{key}"))));
        }
    }
    out.push('\n');
    let num = super::num;
    for t in tables {
        for c in &t.cases {
            out.push_str(&super::csv_field(&c.case.id));
            for n in &params {
                let v = c.case.params.iter().find(|(k, _)| k == n).map(|p| p.1);
                out.push_str(&format!(",{}", num(v)));
            }
            let kind = serde_json::to_value(c.model.kind)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default();
            out.push_str(&format!(
                ",{kind},{},{},{},{},{}",
                super::csv_field(&c.model.method),
                num(Some(c.model.k)),
                num(c.model.tau),
                num(Some(c.model.theta)),
                num(c.ratio)
            ));
            for m in &methods {
                let e = NormTable::entry(c, m);
                out.push_str(&format!(",{}", e.map_or("", |e| e.status.as_str())));
                for i in 0..COLS.len() {
                    out.push_str(&format!(",{}", num(e.and_then(|e| e.values[i]))));
                }
            }
            out.push('\n');
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sig4_rounds_to_four_significant_digits() {
        assert_eq!(sig4(Some(0.177827941004)), "0.1778");
        assert_eq!(sig4(Some(2.8117)), "2.812");
        assert_eq!(sig4(Some(1.0)), "1");
        assert_eq!(sig4(Some(12345.6)), "12350");
        assert_eq!(sig4(Some(-0.5)), "-0.5");
        assert_eq!(sig4(Some(3.0e-7)), "3e-7");
        assert_eq!(sig4(Some(9.99996)), "10");
        assert_eq!(sig4(None), "-");
    }
}
