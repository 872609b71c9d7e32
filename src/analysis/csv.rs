//! `--csv DIR`: the time series behind the figures, one row per arm step, numbers in Rust's
//! shortest round-trip form (the exact f64).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{Metrics, Recording, RuleFiring};
use crate::error::{Error, Result};

/// Writes `time_series.csv` and one `rules_<rule base>.csv` per rule base with firing counts.
pub fn write(r: &Recording, m: &Metrics, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let mut s = String::from(
        "time_s,desired_x_m,desired_y_m,desired_z_m,x_m,y_m,z_m,error_x_m,error_y_m,error_z_m,\
         theta1_rad,theta2_rad,theta3_rad,phi_rad,b_x_m,b_y_m,torque1_nm,torque2_nm,torque3_nm\n",
    );
    let b = r.platform_b_m();
    for n in 0..r.tool_m.len() {
        let t = r.tool_m[n];
        let _ = write!(s, "{}", r.time_s(n));
        // Sample 0 (the initial state) has no desired position: its cells stay empty.
        match n.checked_sub(1).and_then(|k| r.desired_tool_m.get(k)) {
            Some(d) => {
                let e = [t[0] - d[0], t[1] - d[1], t[2] - d[2]];
                let _ = write!(
                    s,
                    ",{},{},{},{},{},{},{},{},{}",
                    d[0], d[1], d[2], t[0], t[1], t[2], e[0], e[1], e[2]
                );
            }
            None => {
                let _ = write!(s, ",,,,{},{},{},,,", t[0], t[1], t[2]);
            }
        }
        let q = r.q_rad.get(n).copied().unwrap_or_default();
        let phi = r.platform.get(n).map_or(f64::NAN, |p| p[2]);
        let bn = b.get(n).copied().unwrap_or([f64::NAN; 2]);
        let tau = r.applied_torque_nm.get(n).copied().unwrap_or_default();
        let _ = writeln!(
            s,
            ",{},{},{},{},{},{},{},{},{}",
            q[0], q[1], q[2], phi, bn[0], bn[1], tau[0], tau[1], tau[2]
        );
    }
    let path = dir.join("time_series.csv");
    std::fs::write(&path, s).map_err(|e| Error::io(&path, e))?;
    written.push(path);
    for (name, f) in [
        ("precompensator", &m.precompensator_rule_firing),
        ("platform", &m.platform_rule_firing),
    ] {
        if let Some(f) = f {
            let path = dir.join(format!("rules_{name}.csv"));
            std::fs::write(&path, firing_csv(f)).map_err(|e| Error::io(&path, e))?;
            written.push(path);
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
