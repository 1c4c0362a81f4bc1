//! The series of one run the figures draw, gathered row by row.

use super::decimate::Decimator;
use crate::log::LogRow;

/// The figures' series of one run, decimated as its rows stream past (from
/// a simulation or from a `log.csv`), in memory that does not grow with the
/// run's duration.
#[derive(Debug, Clone)]
pub struct RunTraces {
    pub name: String,
    pub case: String,
    pub omega: Option<f64>,
    pub(super) error: Decimator,
    /// None when the run's figures do not show them (see [`RunTraces::without_xi`]).
    pub(super) xi: Option<Box<[Decimator; 8]>>,
    pub(super) path: Decimator,
    pub(super) reference: Option<Decimator>,
    /// The plant's true xi (summary.json), drawn beside xi_hat.
    pub xi_true: Option<[f64; 8]>,
    /// An identified xi (identified.json beside the log), drawn beside xi_hat.
    pub xi_identified: Option<[f64; 8]>,
    /// The error and the path against the simulator's ground truth
    /// (`log::truth`), from the first row that has one.
    pub(super) truth_error: Decimator,
    pub(super) truth_path: Decimator,
    pub(super) has_truth: bool,
}

impl RunTraces {
    pub fn new(name: String, case: String, omega: Option<f64>) -> RunTraces {
        RunTraces::with_expected_rows(name, case, omega, 0)
    }

    /// For a run of about `rows` rows (see [`Decimator::with_expected`]).
    pub fn with_expected_rows(name: String, case: String, omega: Option<f64>, rows: u64) -> RunTraces {
        let d = Decimator::with_expected(rows);
        let path = Decimator::path_with_expected(rows);
        RunTraces {
            name,
            case,
            omega,
            error: d.clone(),
            xi: Some(Box::new(std::array::from_fn(|_| d.clone()))),
            path: path.clone(),
            truth_error: d.clone(),
            truth_path: path.clone(),
            reference: Some(path),
            xi_true: None,
            xi_identified: None,
            has_truth: false,
        }
    }

    /// Skip xi_hat(t): Fig. 4 shows it for the adaptive run (or a flight) only.
    pub fn without_xi(mut self) -> RunTraces {
        self.xi = None;
        self
    }

    /// Skip the reference path: Fig. 5 draws it from one run per omega.
    pub fn without_reference(mut self) -> RunTraces {
        self.reference = None;
        self
    }

    /// Whether Fig. 4 takes xi_hat(t) from a run of this case.
    pub fn shows_xi(case: &str) -> bool {
        case == "adaptive" || case == "flight"
    }

    #[inline]
    pub fn push(&mut self, r: &LogRow) {
        self.error.push(r.t, r.e);
        if let Some(xi) = &mut self.xi {
            for (d, v) in xi.iter_mut().zip(r.xi.iter()) {
                d.push(r.t, *v);
            }
        }
        self.path.push(r.pose[0], r.pose[1]);
        if let Some(reference) = &mut self.reference {
            reference.push(r.reference[0], r.reference[1]);
        }
        match &r.truth {
            Some(t) => {
                self.has_truth = true;
                self.truth_error.push(r.t, t.e);
                self.truth_path.push(t.pose[0], t.pose[1]);
            }
            // A row without truth after some with it: a gap.
            None if self.has_truth => {
                self.truth_error.push(r.t, f64::NAN);
                self.truth_path.push(f64::NAN, f64::NAN);
            }
            None => {}
        }
    }

    /// Whether some row had the simulator's truth.
    pub fn has_truth(&self) -> bool {
        self.has_truth
    }

    /// Rows seen.
    pub fn len(&self) -> u64 {
        self.error.len()
    }

    pub fn is_empty(&self) -> bool {
        self.error.is_empty()
    }
}

impl crate::sim::RowSink for RunTraces {
    #[inline]
    fn push(&mut self, row: &LogRow) {
        RunTraces::push(self, row);
    }
}
