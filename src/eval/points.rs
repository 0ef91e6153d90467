//! The dataset table of metric depth from range points (SPEC §7, issue 11): one row per
//! points method, the mean metrics over the pairs every method could score. Rendering only;
//! `aquadepth evaluate --points DIR` runs the pairs.

use super::METRIC_NAMES;
use super::dataset::Skipped;
use super::metrics::{Metrics, mean};
use crate::depth::metric::PointsMethod;
use serde::Serialize;
use serde::ser::SerializeMap;

/// The points file names tried for an image stem `S`, in order.
pub fn points_file_names(stem: &str) -> [String; 3] {
    [
        format!("{stem}_features.csv"),
        format!("{stem}.csv"),
        format!("{stem}.json"),
    ]
}

/// Per-method means over the scored pairs, in the order asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct PointsTable {
    pub pairs: usize,
    pub skipped: Vec<Skipped>,
    pub results: Vec<(PointsMethod, Metrics)>,
    /// Per method: points used and rejected, summed over the pairs.
    pub counts: Vec<(usize, usize)>,
}

impl PointsTable {
    /// From per-pair rows (`rows[pair][method]` = metrics, used, rejected).
    pub fn from_rows(
        methods: &[PointsMethod],
        rows: &[Vec<(Metrics, usize, usize)>],
        skipped: Vec<Skipped>,
    ) -> PointsTable {
        let mut results = Vec::new();
        let mut counts = Vec::new();
        for (i, &m) in methods.iter().enumerate() {
            let col: Vec<Metrics> = rows.iter().map(|r| r[i].0).collect();
            if let Some(mm) = mean(&col) {
                results.push((m, mm));
                counts.push((
                    rows.iter().map(|r| r[i].1).sum(),
                    rows.iter().map(|r| r[i].2).sum(),
                ));
            }
        }
        PointsTable {
            pairs: rows.len(),
            skipped,
            results,
            counts,
        }
    }

    /// Markdown: one row per method, four decimals, then used/rejected totals and skips.
    pub fn markdown(&self) -> String {
        let mut out = String::from("| points method | ");
        out.push_str(&METRIC_NAMES.join(" | "));
        out.push_str(" | used | rejected |\n|---|");
        out.push_str(&"---:|".repeat(METRIC_NAMES.len() + 2));
        out.push('\n');
        for ((m, metrics), (used, rejected)) in self.results.iter().zip(&self.counts) {
            out.push_str(&format!("| {m} |"));
            for v in metrics.values() {
                out.push_str(&format!(" {v:.4} |"));
            }
            out.push_str(&format!(" {used} | {rejected} |\n"));
        }
        out.push_str(&format!(
            "\n{} pairs evaluated (means over images), {} skipped\n",
            self.pairs,
            self.skipped.len()
        ));
        for s in &self.skipped {
            out.push_str(&format!("- skipped {}: {}\n", s.name, s.reason));
        }
        out
    }
}

impl Serialize for PointsTable {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Results<'a>(&'a PointsTable);
        impl Serialize for Results<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(self.0.results.len()))?;
                for (method, metrics) in &self.0.results {
                    m.serialize_entry(method.name(), metrics)?;
                }
                m.end()
            }
        }
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("pairs", &self.pairs)?;
        m.serialize_entry("skipped", &self.skipped)?;
        m.serialize_entry("results", &Results(self))?;
        m.end()
    }
}
