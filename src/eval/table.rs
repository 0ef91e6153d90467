//! Rendering of a [`DatasetReport`] as the paper's Table I: one row per enhancement method,
//! one column per metric (Markdown), or as JSON.

use super::METRIC_NAMES;
use super::dataset::DatasetReport;
use super::metrics::Metrics;

/// Table I in Markdown: a header, one row per method with four decimals, the best value of
/// each column in bold (lowest error, highest δ) when there are several rows, then a line with
/// the number of pairs and one line per skipped file.
pub fn markdown(report: &DatasetReport) -> String {
    let mut out = String::new();
    out.push_str("| method | ");
    out.push_str(&METRIC_NAMES.join(" | "));
    out.push_str(" |\n|---|");
    out.push_str(&"---:|".repeat(METRIC_NAMES.len()));
    out.push('\n');

    let rows: Vec<[f64; 9]> = report.results.iter().map(|(_, m)| m.values()).collect();
    let best: Vec<Option<f64>> = (0..METRIC_NAMES.len())
        .map(|c| {
            let col = rows.iter().map(|r| r[c]);
            if rows.len() < 2 {
                None
            } else if Metrics::higher_is_better(c) {
                col.reduce(f64::max)
            } else {
                col.reduce(f64::min)
            }
        })
        .collect();
    for ((method, _), row) in report.results.iter().zip(&rows) {
        out.push_str(&format!("| {method} |"));
        for (c, v) in row.iter().enumerate() {
            let cell = format!("{v:.4}");
            // Compare as printed, so that ties at four decimals are all bold.
            let is_best = best[c].is_some_and(|b| format!("{b:.4}") == cell);
            if is_best {
                out.push_str(&format!(" **{cell}** |"));
            } else {
                out.push_str(&format!(" {cell} |"));
            }
        }
        out.push('\n');
    }
    out.push_str(&format!(
        "\n{} pairs evaluated (means over images), {} skipped\n",
        report.pairs,
        report.skipped.len()
    ));
    if report.capped.iter().any(|&n| n > 0) {
        let per: Vec<String> = report
            .results
            .iter()
            .zip(&report.capped)
            .map(|((method, _), n)| format!("{method} {n}"))
            .collect();
        out.push_str(&format!(
            "pixels at the far cap (aligned inverse depth below 1/cap), summed over pairs: {}\n",
            per.join(", ")
        ));
    }
    for s in &report.skipped {
        out.push_str(&format!("- skipped {}: {}\n", s.name, s.reason));
    }
    out
}

/// The JSON form `{"pairs": N, "skipped": [...], "results": {"<method>": {...}},
/// "capped": {"<method>": pixels}}`, pretty-printed.
pub fn json(report: &DatasetReport) -> String {
    serde_json::to_string_pretty(report).expect("a report of finite numbers serialises")
}
