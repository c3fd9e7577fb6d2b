//! The paper's Table 1: normalised return mean ± std per dataset and decoder, with the
//! average row (mean of the cell means) and the average-std row (mean of the cell stds).

use super::ResultSet;
use crate::stats::{mean, std};

/// One cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// Episodes (seeds).
    pub n: usize,
    /// Mean normalised return.
    pub mean: f64,
    /// Sample std across seeds.
    pub std: f64,
}

/// The table's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Table1 {
    /// Column labels.
    pub columns: Vec<String>,
    /// Row labels.
    pub datasets: Vec<String>,
    /// `cells[row][col]`, `None` when a dataset has no records for a decoder.
    pub cells: Vec<Vec<Option<Cell>>>,
    /// Per column: mean of cell means over the datasets present.
    pub average: Vec<Option<f64>>,
    /// Per column: mean of cell stds over the datasets present.
    pub average_std: Vec<Option<f64>>,
}

/// Computes the table.
pub fn table1(set: &ResultSet) -> Table1 {
    let cells: Vec<Vec<Option<Cell>>> = set
        .datasets
        .iter()
        .map(|d| {
            set.columns
                .iter()
                .map(|c| {
                    let r = set.returns(d, &c.label);
                    (!r.is_empty()).then(|| Cell {
                        n: r.len(),
                        mean: mean(&r),
                        std: std(&r),
                    })
                })
                .collect()
        })
        .collect();
    let per_col = |f: fn(&Cell) -> f64| -> Vec<Option<f64>> {
        (0..set.columns.len())
            .map(|j| {
                let v: Vec<f64> = cells
                    .iter()
                    .filter_map(|row| row[j].as_ref().map(f))
                    .collect();
                (!v.is_empty()).then(|| mean(&v))
            })
            .collect()
    };
    Table1 {
        columns: set.columns.iter().map(|c| c.label.clone()).collect(),
        datasets: set.datasets.clone(),
        average: per_col(|c| c.mean),
        average_std: per_col(|c| c.std),
        cells,
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.1}"))
}

impl Table1 {
    /// Markdown, one row per dataset, then `average` and `average std`.
    pub fn markdown(&self) -> String {
        let mut s = format!("| dataset | {} |\n", self.columns.join(" | "));
        s.push_str(&format!("|---|{}\n", "---|".repeat(self.columns.len())));
        for (d, row) in self.datasets.iter().zip(&self.cells) {
            let cells: Vec<String> = row
                .iter()
                .map(|c| c.map_or("–".into(), |c| format!("{:.1} ± {:.1}", c.mean, c.std)))
                .collect();
            s.push_str(&format!("| {d} | {} |\n", cells.join(" | ")));
        }
        let avg: Vec<String> = self.average.iter().map(|v| opt(*v)).collect();
        let avg_std: Vec<String> = self.average_std.iter().map(|v| opt(*v)).collect();
        s.push_str(&format!("| average | {} |\n", avg.join(" | ")));
        s.push_str(&format!("| average std | {} |\n", avg_std.join(" | ")));
        s
    }

    /// CSV in long form (`dataset,decoder,n,mean,std`), with `average` rows whose `std` is the
    /// average std.
    pub fn csv(&self) -> String {
        let mut s = String::from("dataset,decoder,n,mean,std\n");
        for (d, row) in self.datasets.iter().zip(&self.cells) {
            for (c, cell) in self.columns.iter().zip(row) {
                if let Some(cell) = cell {
                    s.push_str(&format!(
                        "{},{},{},{},{}\n",
                        csv_field(d),
                        csv_field(c),
                        cell.n,
                        cell.mean,
                        cell.std
                    ));
                }
            }
        }
        for (j, c) in self.columns.iter().enumerate() {
            if let (Some(m), Some(sd)) = (self.average[j], self.average_std[j]) {
                let n: usize = self.cells.iter().filter_map(|r| r[j].map(|c| c.n)).sum();
                s.push_str(&format!("average,{},{n},{m},{sd}\n", csv_field(c)));
            }
        }
        s
    }
}

/// Quotes a CSV field when it holds a comma or quote (sweep labels hold commas).
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
