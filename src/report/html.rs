//! `index.html`: one self-contained page that opens from disk (no network): the tuning table,
//! the normalised tables, the identification table, and the charts. Tables sort on a header
//! click and filter on a text field (plain inlined JavaScript); failed rows (and failed cells of
//! the wide table) are highlighted; each row links to its case's charts (anchors `chart-NAME`).

use super::table::{model_cells, model_headers, sig4, NormTable, COLS, WIDE_COLS};
use super::{ident_cells, is_controller_row, table_metrics, IDENT_HEADER};
use crate::eval::CaseResult;
use crate::studio::problem::{Problem, TableLayout};
use std::collections::HashMap;
use std::fmt::Write as _;

pub(crate) fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;font-size:13px;margin-bottom:1em}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right;white-space:nowrap}td.l,th.l{text-align:left}thead th{background:#f3f3f3;cursor:pointer;user-select:none;position:sticky;top:0}thead th[data-dir=asc]::after{content:' \\25B2'}thead th[data-dir=desc]::after{content:' \\25BC'}tr.failed,td.failed{background:#fde2e2}input.filter{margin:4px 0 6px;padding:3px 6px;width:22em}img{max-width:880px;border:1px solid #ddd;margin:6px}.wrap{overflow-x:auto}a.c{margin-right:4px}";

/// Sorting (numbers numerically, missing values last) and filtering, for every
/// `table.sortable` and `input.filter`.
const SCRIPT: &str = r#"<script>
(function(){
function val(c){var s=c.getAttribute('data-v');return s===null?c.textContent.trim():s;}
document.querySelectorAll('table.sortable').forEach(function(t){
  var head=t.tHead.rows[t.tHead.rows.length-1].cells;
  Array.prototype.forEach.call(head,function(th,i){th.addEventListener('click',function(){
    var body=t.tBodies[0],rows=Array.prototype.slice.call(body.rows),asc=th.getAttribute('data-dir')!=='asc';
    Array.prototype.forEach.call(head,function(h){h.removeAttribute('data-dir');});
    th.setAttribute('data-dir',asc?'asc':'desc');
    rows.sort(function(a,b){
      var x=val(a.cells[i]),y=val(b.cells[i]),nx=parseFloat(x),ny=parseFloat(y),c;
      if(!isNaN(nx)&&!isNaN(ny)){c=nx-ny;}else if(isNaN(nx)!==isNaN(ny)){return isNaN(nx)?1:-1;}else{c=x.localeCompare(y);}
      return asc?c:-c;});
    rows.forEach(function(r){body.appendChild(r);});
  });});
});
document.querySelectorAll('input.filter').forEach(function(f){
  var t=document.getElementById(f.getAttribute('data-table'));
  f.addEventListener('input',function(){
    var q=f.value.toLowerCase();
    Array.prototype.forEach.call(t.tBodies[0].rows,function(r){r.style.display=r.textContent.toLowerCase().indexOf(q)>=0?'':'none';});
  });
});
})();
</script>
"#;

/// The prefixes of per-case chart names (`PREFIX-CASEID`).
const CASE_CHARTS: [&str; 6] = [
    "load",
    "setpoint",
    "nyquist",
    "bode",
    "relay",
    "nyquist-ident",
];

/// Links to the charts of case `id` (its own charts, else the small multiples).
fn chart_links(id: &str, charts: &[String]) -> String {
    let mut s = String::new();
    for pre in CASE_CHARTS {
        let name = format!("{pre}-{id}");
        if charts.contains(&name) {
            let _ = write!(
                s,
                "<a class=c href=\"#chart-{}\">{pre}</a>",
                html_escape(&name)
            );
        }
    }
    s
}

/// The links of every case: its own charts, else its panel of the small multiples.
fn all_links(results: &[CaseResult], charts: &[String]) -> HashMap<String, String> {
    let pages: HashMap<String, String> = super::sweep::multiples_pages(results)
        .into_iter()
        .filter(|(_, c)| charts.contains(c))
        .collect();
    results
        .iter()
        .map(|r| {
            let mut l = chart_links(&r.id, charts);
            if l.is_empty() {
                if let Some(m) = pages.get(&r.id) {
                    l = format!(
                        "<a class=c href=\"#chart-{}\">responses</a>",
                        html_escape(m)
                    );
                }
            }
            (r.id.clone(), l)
        })
        .collect()
}

fn open_table(s: &mut String, id: &str, head: &str) {
    let _ = writeln!(
        s,
        "<input class=filter data-table=\"{id}\" placeholder=\"filter rows\"><div class=wrap><table class=sortable id=\"{id}\"><thead>{head}</thead><tbody>"
    );
}

fn tuning_table(s: &mut String, results: &[CaseResult], links: &HashMap<String, String>) {
    let head = "<tr><th class=l>case</th><th class=l>plant</th><th class=l>controller</th><th class=l>status</th><th>Kc</th><th>Ti</th><th>Td</th><th>GM</th><th>GM low</th><th>PM deg</th><th>Ms</th><th>IAE load</th><th>IAE sp</th><th>overshoot</th><th class=l>charts</th></tr>";
    open_table(s, "t-tuning", head);
    for r in results {
        let links = &links[&r.id];
        for row in r.rows.iter().filter(|x| is_controller_row(x)) {
            let cls = if row.failed() { " class=failed" } else { "" };
            let _ = writeln!(
                s,
                "<tr{cls}><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l title=\"{}\">{}</td><td>{}</td><td class=l>{links}</td></tr>",
                html_escape(&r.id),
                html_escape(&r.expression),
                html_escape(&row.label),
                html_escape(row.reason.as_deref().unwrap_or("")),
                html_escape(&row.status),
                table_metrics(row).join("</td><td>")
            );
        }
    }
    s.push_str("</tbody></table></div>\n");
}

fn norm_long(s: &mut String, k: usize, t: &NormTable, links: &HashMap<String, String>) {
    let mut head = String::from("<tr><th class=l>case</th>");
    for h in model_headers(t.kind) {
        let _ = write!(head, "<th>{}</th>", html_escape(h));
    }
    head.push_str("<th class=l>controller</th>");
    for i in 0..COLS.len() {
        let _ = write!(head, "<th>{}</th>", html_escape(t.header(i)));
    }
    head.push_str("<th class=l>charts</th></tr>");
    open_table(s, &format!("t-norm{k}"), &head);
    for c in &t.cases {
        let model: Vec<String> = model_cells(c).into_iter().map(sig4).collect();
        let links = &links[&c.case.id];
        for e in &c.entries {
            let cls = if e.failed { " class=failed" } else { "" };
            let vals: Vec<String> = e.values.iter().map(|v| sig4(*v)).collect();
            let _ = writeln!(
                s,
                "<tr{cls}><td class=l>{}</td><td>{}</td><td class=l>{}</td><td>{}</td><td class=l>{links}</td></tr>",
                html_escape(&c.case.id),
                model.join("</td><td>"),
                html_escape(&e.label),
                vals.join("</td><td>")
            );
        }
    }
    s.push_str("</tbody></table></div>\n");
}

fn norm_wide(s: &mut String, k: usize, t: &NormTable, links: &HashMap<String, String>) {
    let mh = model_headers(t.kind);
    let mut head = format!("<tr><th colspan={}></th>", 1 + mh.len());
    for m in &t.methods {
        let _ = write!(
            head,
            "<th colspan={}>{}</th>",
            WIDE_COLS.len(),
            html_escape(m)
        );
    }
    head.push_str("<th></th></tr><tr><th class=l>case</th>");
    for h in mh {
        let _ = write!(head, "<th>{}</th>", html_escape(h));
    }
    for _ in &t.methods {
        for &i in &WIDE_COLS {
            let _ = write!(head, "<th>{}</th>", html_escape(t.header(i)));
        }
    }
    head.push_str("<th class=l>charts</th></tr>");
    open_table(s, &format!("t-norm{k}"), &head);
    for c in &t.cases {
        let any_failed = c.entries.iter().any(|e| e.failed);
        let cls = if any_failed { " class=failed" } else { "" };
        let _ = write!(s, "<tr{cls}><td class=l>{}</td>", html_escape(&c.case.id));
        for v in model_cells(c) {
            let _ = write!(s, "<td>{}</td>", sig4(v));
        }
        for m in &t.methods {
            let e = NormTable::entry(c, m);
            let fc = if e.is_some_and(|e| e.failed) {
                " class=failed"
            } else {
                ""
            };
            for &i in &WIDE_COLS {
                let _ = write!(s, "<td{fc}>{}</td>", sig4(e.and_then(|e| e.values[i])));
            }
        }
        let _ = writeln!(s, "<td class=l>{}</td></tr>", links[&c.case.id]);
    }
    s.push_str("</tbody></table></div>\n");
}

fn plant_table(s: &mut String, results: &[CaseResult], links: &HashMap<String, String>) {
    s.push_str("<h2>Plant analysis</h2>\n<p>The ultimate point (the first -180 deg crossing: Ku, wu, Pu = 2 pi/wu) and the interval of proportional gains k that stabilise the plant.</p>\n");
    let mut head = String::from("<tr>");
    for (i, h) in super::PLANT_HEADER.iter().enumerate() {
        let cls = if i < 3 || i == 6 { " class=l" } else { "" };
        let _ = write!(head, "<th{cls}>{}</th>", html_escape(h));
    }
    head.push_str("<th class=l>charts</th></tr>");
    open_table(s, "t-plant", &head);
    for r in results {
        let links = &links[&r.id];
        for row in r.rows.iter().filter(|x| super::is_plant_row(x)) {
            let cls = if row.failed() { " class=failed" } else { "" };
            let c = super::plant_cells(r, row).map(|c| html_escape(&c.replace('`', "")));
            let _ = writeln!(
                s,
                "<tr{cls}><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=l>{}</td><td class=l>{links}</td></tr>",
                c[0], c[1], c[2], c[3], c[4], c[5], c[6]
            );
        }
    }
    s.push_str("</tbody></table></div>\n");
}

fn ident_table(s: &mut String, results: &[CaseResult], links: &HashMap<String, String>) {
    s.push_str("<h2>Identified models</h2>\n");
    let mut head = String::from("<tr>");
    for h in IDENT_HEADER {
        let _ = write!(head, "<th class=l>{}</th>", html_escape(h));
    }
    head.push_str("<th class=l>charts</th></tr>");
    open_table(s, "t-ident", &head);
    for r in results {
        let links = &links[&r.id];
        for row in r.rows.iter().filter(|x| x.task == "identify") {
            let cls = if row.failed() { " class=failed" } else { "" };
            let cells = ident_cells(r, row).map(|c| html_escape(&c.replace('`', "")));
            let _ = writeln!(
                s,
                "<tr{cls}><td class=l>{}</td><td class=l>{links}</td></tr>",
                cells.join("</td><td class=l>")
            );
        }
    }
    s.push_str("</tbody></table></div>\n");
}

/// The page.
pub fn index_html(p: &Problem, results: &[CaseResult], charts: &[String]) -> String {
    index_html_with(p, results, charts, None)
}

/// The page, with `digest` (the statistics of a streaming run, whose `results` are its first
/// cases only) after the file links; a streaming run writes no normalised table files.
pub(crate) fn index_html_with(
    p: &Problem,
    results: &[CaseResult],
    charts: &[String],
    digest: Option<&str>,
) -> String {
    let mut s = String::from("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>");
    s.push_str(&html_escape(&p.name));
    let _ = writeln!(s, "</title><style>{STYLE}</style></head><body>");
    let _ = writeln!(
        s,
        "<h1>{}</h1><p>{}</p>",
        html_escape(&p.name),
        html_escape(&p.description)
    );
    let tables = super::table::norm_tables(results);
    let links = all_links(results, charts);
    let mut files = vec!["cases.csv", "cases.json", "summary.md"];
    if !tables.is_empty() && digest.is_none() {
        files.extend(["table-wide.csv", "table.tex"]);
    }
    files.push("manifest.json");
    let file_links: Vec<String> = files
        .iter()
        .map(|f| format!("<a href=\"{f}\">{f}</a>"))
        .collect();
    let _ = writeln!(s, "<p>Files: {}.</p>", file_links.join(", "));
    if let Some(d) = digest {
        s.push_str(d);
    }
    // the controller table only where there are controllers (an identification study has none)
    let tuning = super::has_controller_rows(results);
    let plants = super::has_plant_rows(results);
    // the plant table first, as in summary.md
    if plants {
        plant_table(&mut s, results, &links);
    }
    if !tables.is_empty() {
        s.push_str("<h2>Normalised tuning table</h2>\n<p>K, tau and theta of the plant as the rules see it (exact, or Skogestad's half rule); GM, PM, Ms of the loop; IAE of a unit load step at the plant input. Click a header to sort.</p>\n");
    }
    for (k, t) in tables.iter().enumerate() {
        let _ = writeln!(s, "<h3>{}</h3>", html_escape(t.title()));
        match p.report.table {
            TableLayout::Long => norm_long(&mut s, k, t, &links),
            TableLayout::Wide => norm_wide(&mut s, k, t, &links),
        }
    }
    if tuning {
        if !tables.is_empty() || plants {
            s.push_str("<h2>Tuning table</h2>\n<p>Ideal-form PID parameters; margins of the loop; IAE of unit load (plant input) and set-point steps.</p>\n");
        }
        tuning_table(&mut s, results, &links);
    }
    if let Some(e) = &p.report.errors {
        s.push_str(&super::study::summary_html(
            e,
            &super::study::studies(e, results),
        ));
    } else if super::has_ident(results) {
        ident_table(&mut s, results, &links);
    }
    s.push_str("<h2>Charts</h2>\n");
    for c in charts {
        let c = html_escape(c);
        let _ = writeln!(
            s,
            "<div id=\"chart-{c}\"><a href=\"charts/{c}.svg\"><img src=\"charts/{c}.png\" alt=\"{c}\"></a></div>"
        );
    }
    s.push_str(SCRIPT);
    s.push_str("</body></html>\n");
    s
}
