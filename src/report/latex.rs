//! `table.tex`: the normalised tuning tables as booktabs `tabular`s for papers (needs
//! `\usepackage{booktabs}`), numbers to 4 significant digits, units in the header. The layout
//! follows `[report] table`: long (a row per case and controller) or wide (a row per case, a
//! column group per method with `\cmidrule`s).

use super::table::{model_cells, sig4, NormTable, COLS, WIDE_COLS};
use crate::eval::NormKind;
use crate::studio::problem::TableLayout;

/// Text escaped for LaTeX's text mode.
pub fn tex_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '\\' => o.push_str("\\textbackslash{}"),
            '&' | '%' | '$' | '#' | '_' | '{' | '}' => {
                o.push('\\');
                o.push(ch);
            }
            '~' => o.push_str("\\textasciitilde{}"),
            '^' => o.push_str("\\textasciicircum{}"),
            '<' => o.push_str("$<$"),
            '>' => o.push_str("$>$"),
            _ => o.push(ch),
        }
    }
    o
}

/// A number cell: 4 significant digits in math mode (`--` when missing).
fn cell(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => {
            let s = sig4(Some(v));
            match s.split_once('e') {
                Some((m, e)) => format!("${m}\\times 10^{{{e}}}$"),
                None => format!("${s}$"),
            }
        }
        _ => "--".into(),
    }
}

fn model_head(kind: NormKind) -> Vec<&'static str> {
    if kind == NormKind::Integrating {
        vec!["$K$", "$\\theta$ (s)"]
    } else {
        vec!["$K$", "$\\tau$ (s)", "$\\theta$ (s)", "$\\theta/\\tau$"]
    }
}

fn col_head(kind: NormKind, i: usize) -> &'static str {
    let int = kind == NormKind::Integrating;
    match (i, int) {
        (0, false) => "$K K_c$",
        (0, true) => "$K K_c \\theta$",
        (1, false) => "$T_i/\\tau$",
        (1, true) => "$T_i/\\theta$",
        (2, false) => "$T_d/\\tau$",
        (2, true) => "$T_d/\\theta$",
        (3, _) => "GM",
        (4, _) => "PM (deg)",
        (5, _) => "$M_s$",
        _ => "IAE$_\\mathrm{load}$ (s)",
    }
}

fn long(t: &NormTable, s: &mut String) {
    let mh = model_head(t.kind);
    s.push_str(&format!(
        "\\begin{{tabular}}{{l{}l{}}}\n\\toprule\n",
        "r".repeat(mh.len()),
        "r".repeat(COLS.len())
    ));
    let mut head = vec!["case"];
    head.extend(mh);
    head.push("controller");
    head.extend((0..COLS.len()).map(|i| col_head(t.kind, i)));
    s.push_str(&format!("{} \\\\\n\\midrule\n", head.join(" & ")));
    for c in &t.cases {
        let model: Vec<String> = model_cells(c).into_iter().map(cell).collect();
        for e in &c.entries {
            let label = if e.failed {
                format!("{} (failed)", tex_escape(&e.label))
            } else {
                tex_escape(&e.label)
            };
            let vals: Vec<String> = e.values.iter().map(|v| cell(*v)).collect();
            s.push_str(&format!(
                "{} & {} & {} & {} \\\\\n",
                tex_escape(&c.case.id),
                model.join(" & "),
                label,
                vals.join(" & ")
            ));
        }
    }
    s.push_str("\\bottomrule\n\\end{tabular}\n");
}

fn wide(t: &NormTable, s: &mut String) {
    let mh = model_head(t.kind);
    let lead = 1 + mh.len();
    let g = WIDE_COLS.len();
    s.push_str(&format!(
        "\\begin{{tabular}}{{l{}{}}}\n\\toprule\n",
        "r".repeat(mh.len()),
        "r".repeat(g * t.methods.len())
    ));
    let mut groups = vec![String::new(); lead];
    let mut rules = String::new();
    for (k, m) in t.methods.iter().enumerate() {
        groups.push(format!("\\multicolumn{{{g}}}{{c}}{{{}}}", tex_escape(m)));
        let a = lead + k * g + 1;
        rules.push_str(&format!("\\cmidrule(lr){{{a}-{}}}", a + g - 1));
    }
    s.push_str(&format!("{} \\\\\n{rules}\n", groups.join(" & ")));
    let mut head = vec!["case"];
    head.extend(mh);
    for _ in &t.methods {
        head.extend(WIDE_COLS.iter().map(|&i| col_head(t.kind, i)));
    }
    s.push_str(&format!("{} \\\\\n\\midrule\n", head.join(" & ")));
    for c in &t.cases {
        let mut cells = vec![tex_escape(&c.case.id)];
        cells.extend(model_cells(c).into_iter().map(cell));
        for m in &t.methods {
            let e = NormTable::entry(c, m);
            cells.extend(WIDE_COLS.iter().map(|&i| cell(e.and_then(|e| e.values[i]))));
        }
        s.push_str(&format!("{} \\\\\n", cells.join(" & ")));
    }
    s.push_str("\\bottomrule\n\\end{tabular}\n");
}

/// `table.tex`: one `tabular` per model kind, each after a comment naming the family.
pub fn table_tex(name: &str, tables: &[NormTable], layout: TableLayout) -> String {
    let mut s = format!(
        "% {}: normalised tuning table written by loopstudio; needs \\usepackage{{booktabs}}.\n",
        tex_escape(name)
    );
    for t in tables {
        s.push_str(&format!("% {}\n", t.title()));
        match layout {
            TableLayout::Long => long(t, &mut s),
            TableLayout::Wide => wide(t, &mut s),
        }
        s.push('\n');
    }
    s
}
