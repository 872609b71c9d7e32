//! `--csv DIR`: the time series behind the figures, one row per arm step, numbers in Rust's
//! shortest round-trip form (the exact f64).

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};

use super::series::Sample;
use super::{Metrics, Recording, RuleFiring};
use crate::error::{Error, Result};

/// The columns of `time_series.csv`.
const HEADER: &str = "time_s,desired_x_m,desired_y_m,desired_z_m,x_m,y_m,z_m,error_x_m,error_y_m,error_z_m,\
     theta1_rad,theta2_rad,theta3_rad,phi_rad,b_x_m,b_y_m,torque1_nm,torque2_nm,torque3_nm\n";

/// `time_series.csv`, written row by row as the samples go by.
pub(crate) struct TimeSeriesCsv {
    path: PathBuf,
    out: BufWriter<File>,
    output: crate::fsutil::Output,
}

impl TimeSeriesCsv {
    /// Creates `dir/time_series.csv` (and `dir`) and writes the header.
    pub fn create(dir: &Path) -> Result<TimeSeriesCsv> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join("time_series.csv");
        // Rewritten in place on a re-run, but renamed into place only when whole.
        let output = crate::fsutil::Output::new(&path, true, "--csv")?;
        let mut out = BufWriter::new(output.create()?);
        out.write_all(HEADER.as_bytes())
            .map_err(|e| Error::io(&path, e))?;
        Ok(TimeSeriesCsv { path, out, output })
    }

    /// Writes one sample's row.
    pub fn row(&mut self, s: &Sample) -> Result<()> {
        self.write_row(s).map_err(|e| Error::io(&self.path, e))
    }

    fn write_row(&mut self, s: &Sample) -> std::io::Result<()> {
        let (t, w) = (s.tool_m, &mut self.out);
        write!(w, "{}", s.time_s)?;
        // Sample 0 (the initial state) has no desired position: its cells stay empty.
        match s.desired_tool_m {
            Some(d) => {
                let e = [t[0] - d[0], t[1] - d[1], t[2] - d[2]];
                write!(
                    w,
                    ",{},{},{},{},{},{},{},{},{}",
                    d[0], d[1], d[2], t[0], t[1], t[2], e[0], e[1], e[2]
                )?;
            }
            None => write!(w, ",,,,{},{},{},,,", t[0], t[1], t[2])?,
        }
        let (q, tau) = (s.q_rad, s.applied_torque_nm);
        let phi = s.platform.map_or(f64::NAN, |p| p[2]);
        let b = s.b_m.unwrap_or([f64::NAN; 2]);
        writeln!(
            w,
            ",{},{},{},{},{},{},{},{},{}",
            q[0], q[1], q[2], phi, b[0], b[1], tau[0], tau[1], tau[2]
        )
    }

    /// Flushes the file and moves it into place; returns its path.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        drop(self.out);
        self.output.commit()
    }
}

/// Writes `time_series.csv` of a recording in memory, and the rule-firing files.
pub fn write(r: &Recording, m: &Metrics, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut csv = TimeSeriesCsv::create(dir)?;
    r.for_each_sample(&mut |s| csv.row(s))?;
    let mut written = vec![csv.finish()?];
    written.extend(write_firings(m, dir)?);
    Ok(written)
}

/// Writes one `rules_<rule base>.csv` per rule base with firing counts.
pub(crate) fn write_firings(m: &Metrics, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    for (name, f) in [
        ("precompensator", &m.precompensator_rule_firing),
        ("platform", &m.platform_rule_firing),
    ] {
        if let Some(f) = f {
            let path = dir.join(format!("rules_{name}.csv"));
            written.push(crate::fsutil::write_output(
                &path,
                true,
                "--csv",
                firing_csv(f).as_bytes(),
            )?);
        }
    }
    Ok(written)
}

fn firing_csv(f: &RuleFiring) -> String {
    let mut s = format!(
        "rule,{},{},fired,strength_sum\n",
        f.input_names.0, f.input_names.1
    );
    for k in 0..f.labels.len() {
        let _ = writeln!(
            s,
            "{},{},{},{},{}",
            f.labels[k], f.terms[k].0, f.terms[k].1, f.fired[k], f.strength[k]
        );
    }
    s
}
