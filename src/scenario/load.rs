//! Loading a scenario: parsing (with the migration of older recorded scenarios), its rule bases and sampled path, the trajectory it describes, and writing it back as TOML.

use std::path::{Path, PathBuf};

use super::validate::{check_feasible, validate, validate_reach, Checker};
use super::*;
use crate::error::{Error, Result};

impl RuleBase {
    /// Parses and compiles FCL text; `origin` names it in errors.
    pub fn parse(text: String, origin: PathBuf) -> Result<Self> {
        let block = fcl::parse(&text, &origin)?;
        let engine = Engine::new(&block, &origin)?;
        Ok(RuleBase {
            origin,
            text,
            block,
            engine,
        })
    }

    /// Reads, parses and compiles an FCL file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = crate::input::read_text(path)?;
        Self::parse(text, path.to_path_buf())
    }

    /// Refuses a rule base the precompensator cannot run (inputs `e`, `de`; output `m`),
    /// the same way in every tool that takes one.
    pub(crate) fn expect_precompensator(&self) -> Result<()> {
        self.expect_signature(&["e", "de"], &["m"], "precompensator")
    }

    /// Refuses a rule base the platform controller cannot run (inputs `rho`, `theta`;
    /// output `gamma`).
    pub(crate) fn expect_platform(&self) -> Result<()> {
        self.expect_signature(&["rho", "theta"], &["gamma"], "platform")
    }

    /// Checks the variable names a controller expects, so a wrong file fails at load.
    fn expect_signature(&self, inputs: &[&str], outputs: &[&str], role: &str) -> Result<()> {
        let names = |v: Vec<&str>| v.join(", ");
        let got_in: Vec<&str> = self.block.inputs.iter().map(|v| v.name.as_str()).collect();
        let got_out: Vec<&str> = self.block.outputs.iter().map(|v| v.name.as_str()).collect();
        let same = |a: &[&str], b: &[&str]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.eq_ignore_ascii_case(y))
        };
        if !same(&got_in, inputs) || !same(&got_out, outputs) {
            return Err(Error::invalid(
                &self.origin,
                "FUNCTION_BLOCK",
                format!(
                    "a {role} rule base needs inputs ({}) and outputs ({}), this one has ({}) and ({})",
                    names(inputs.to_vec()),
                    names(outputs.to_vec()),
                    names(got_in),
                    names(got_out)
                ),
            ));
        }
        Ok(())
    }
}

impl LoadedScenario {
    /// `<name>.mcap` in the working directory, the output when none is named. Only a plain
    /// name qualifies (`crate::fsutil::is_plain_name`): a name with a path in it would
    /// write elsewhere.
    pub fn default_output(&self) -> Result<PathBuf> {
        let name = &self.scenario.name;
        if crate::fsutil::is_plain_name(name) {
            Ok(PathBuf::from(format!("{name}.mcap")))
        } else {
            Err(Error::invalid(
                &self.origin,
                "name",
                format!(
                    "{name:?} is not a plain file name (letters, digits, `.`, `_`, `-`); pass --out to name the recording"
                ),
            ))
        }
    }

    /// The built-in default scenario with the shipped rule bases.
    pub fn default_scenario() -> Result<Self> {
        Self::from_scenario(
            Scenario::default(),
            PathBuf::from("<default>"),
            None,
            &RuleOverrides::default(),
        )
    }

    /// Reads, parses and validates a scenario file, then loads its rule bases (paths in the
    /// file are relative to it; overrides relative to the working directory).
    pub fn load(path: &Path, overrides: &RuleOverrides) -> Result<Self> {
        Self::load_text(path, crate::input::read_text(path)?, overrides)
    }

    /// [`LoadedScenario::load`] of a scenario file's text, read by the caller (which names
    /// the file that pointed to it when it cannot be read).
    pub(crate) fn load_text(path: &Path, text: String, overrides: &RuleOverrides) -> Result<Self> {
        let scenario = parse_scenario(&text, path)?;
        Self::from_scenario(scenario, path.to_path_buf(), path.parent(), overrides)
            .map_err(|e| at_line(e, path, &text))
    }

    /// Validates a scenario and loads its rule bases (relative to `base_dir`, unless overridden).
    pub fn from_scenario(
        scenario: Scenario,
        origin: PathBuf,
        base_dir: Option<&Path>,
        overrides: &RuleOverrides,
    ) -> Result<Self> {
        validate(&scenario, &origin)?;
        let load = |override_path: &Option<PathBuf>,
                    configured: &Option<PathBuf>,
                    field: &str,
                    builtin: &str,
                    builtin_name: &str|
         -> Result<RuleBase> {
            if let Some(p) = override_path {
                return RuleBase::read(p);
            }
            match configured {
                None => RuleBase::parse(builtin.to_string(), PathBuf::from(builtin_name)),
                Some(p) => {
                    let resolved = match base_dir {
                        Some(dir) if p.is_relative() => dir.join(p),
                        _ => p.clone(),
                    };
                    let text = crate::input::read_referenced(&resolved, &origin, field, "rule base")?;
                    RuleBase::parse(text, resolved)
                }
            }
        };
        let precompensator_rules = load(
            &overrides.precompensator,
            &scenario.precompensator.rules,
            "precompensator.rules",
            DEFAULT_PRECOMPENSATOR_FCL,
            "fixtures/rulebases/precompensator.fcl",
        )?;
        let platform_rules = load(
            &overrides.platform,
            &scenario.platform_controller.rules,
            "platform_controller.rules",
            DEFAULT_PLATFORM_FCL,
            "fixtures/rulebases/platform.fcl",
        )?;
        let samples = match (&scenario.task.file, scenario.task.kind()) {
            (Some(p), TaskKind::Samples) => {
                let resolved = match base_dir {
                    Some(dir) if p.is_relative() => dir.join(p),
                    _ => p.clone(),
                };
                let text = crate::input::read_referenced(&resolved, &origin, "task.file", "sampled path")?;
                Some(SampledPath::parse(text, resolved)?)
            }
            _ => None,
        };
        let loaded = Self::assemble(scenario, origin, precompensator_rules, platform_rules, samples)?;
        // A recording is what happened and replays as it is; a new run must be possible.
        check_feasible(&loaded)?;
        Ok(loaded)
    }

    /// A scenario with rule bases (and sampled path) already in hand (a recording's own):
    /// its paths are not read.
    pub(crate) fn from_parts(
        scenario: Scenario,
        origin: PathBuf,
        precompensator_rules: RuleBase,
        platform_rules: RuleBase,
        samples: Option<SampledPath>,
    ) -> Result<Self> {
        validate(&scenario, &origin)?;
        Self::assemble(scenario, origin, precompensator_rules, platform_rules, samples)
    }

    /// A validated scenario with its rule bases, once they have the variables the
    /// controllers read and the trajectory can be built and starts where the arm reaches.
    fn assemble(
        scenario: Scenario,
        origin: PathBuf,
        precompensator_rules: RuleBase,
        platform_rules: RuleBase,
        samples: Option<SampledPath>,
    ) -> Result<Self> {
        precompensator_rules.expect_precompensator()?;
        platform_rules.expect_platform()?;
        if scenario.task.kind() == TaskKind::Samples && samples.is_none() {
            return Err(Error::invalid(
                &origin,
                "task.file",
                "the sampled path is missing",
            ));
        }
        let loaded = LoadedScenario {
            origin,
            scenario,
            precompensator_rules,
            platform_rules,
            samples,
        };
        build_trajectory(&loaded.scenario.task, loaded.samples.as_ref(), &loaded.origin)?;
        validate_reach(
            &Checker {
                origin: &loaded.origin,
            },
            &loaded,
        )?;
        Ok(loaded)
    }

    /// The same experiment moved on the floor: turned by `turn_rad` about the world's z axis,
    /// then shifted by `shift_m`; the task (its points, a circle's start angle, a sampled
    /// path's rows) and the start heading move together, so the physics must not notice
    /// (ARCHITECTURE.md, "The network's form").
    pub fn moved_on_floor(&self, turn_rad: f64, shift_m: [f64; 2]) -> LoadedScenario {
        let (sin, cos) = crate::math::sin_cos(turn_rad);
        let point = |p: [f64; 3]| {
            [
                cos * p[0] - sin * p[1] + shift_m[0],
                sin * p[0] + cos * p[1] + shift_m[1],
                p[2],
            ]
        };
        let mut moved = self.clone();
        let t = &mut moved.scenario.task;
        match t.kind() {
            TaskKind::Line => {
                t.start_m = Some(point(self.scenario.task.start_m()));
                t.goal_m = Some(point(self.scenario.task.goal_m()));
            }
            TaskKind::Circle => {
                t.center_m = t.center_m.map(point);
                t.start_angle_rad = Some(t.start_angle_rad.unwrap_or(0.0) + turn_rad);
            }
            TaskKind::Waypoints => {
                t.points_m = t.points_m.as_ref().map(|p| p.iter().map(|&x| point(x)).collect())
            }
            TaskKind::Samples => {}
        }
        moved.scenario.initial.heading_rad += turn_rad;
        if let Some(path) = &self.samples {
            let (times_s, points_m) = path.spline.rows();
            let points_m: Vec<[f64; 3]> = points_m.iter().map(|&p| point(p)).collect();
            let mut text = String::from("t_s,x_m,y_m,z_m\n");
            for (t, p) in times_s.iter().zip(&points_m) {
                text.push_str(&format!("{t},{},{},{}\n", p[0], p[1], p[2]));
            }
            moved.samples = Some(SampledPath {
                origin: path.origin.clone(),
                spline: crate::model::trajectory::Samples::new(times_s, &points_m),
                text,
            });
        }
        moved
    }

    /// X_E(t) of the task. A scenario changed after loading must still be valid.
    pub fn trajectory(&self) -> Trajectory {
        build_trajectory(&self.scenario.task, self.samples.as_ref(), &self.origin)
            .expect("validated when loaded: the task builds")
    }
}

/// The trajectory a validated `[task]` table describes; a waypoint corner that cannot be
/// rounded is the one error left to find here.
pub(crate) fn build_trajectory(
    task: &Task,
    samples: Option<&SampledPath>,
    origin: &Path,
) -> Result<Trajectory> {
    use crate::model::trajectory as tr;
    Ok(match task.kind() {
        TaskKind::Line => Trajectory::Line(tr::Line {
            start_m: task.start_m(),
            goal_m: task.goal_m(),
            move_duration_s: task.move_duration_s(),
        }),
        TaskKind::Circle => Trajectory::Circle(tr::Circle::new(
            task.center_m.unwrap_or_default(),
            task.radius_m.unwrap_or(1.0),
            task.period_s.unwrap_or(1.0),
            task.turns.unwrap_or(1.0),
            task.start_angle_rad.unwrap_or(0.0),
        )),
        TaskKind::Waypoints => {
            let points = task.points_m.clone().unwrap_or_default();
            let corner_field = if task.corner_radius_m.is_some() {
                "task.corner_radius_m"
            } else {
                "task.points_m"
            };
            Trajectory::Waypoints(
                tr::Waypoints::new(
                    &points,
                    task.speed_mps.unwrap_or(1.0),
                    task.corner_radius_m.unwrap_or(0.0),
                )
                .map_err(|e| {
                    Error::invalid(
                        origin,
                        if e.message.contains("equal") {
                            "task.points_m".to_string()
                        } else {
                            corner_field.to_string()
                        },
                        format!("waypoint {} {:?}: {}", e.waypoint, points[e.waypoint], e.message),
                    )
                })?,
            )
        }
        TaskKind::Samples => Trajectory::Samples(
            samples
                .ok_or_else(|| Error::invalid(origin, "task.file", "the sampled path is missing"))?
                .spline
                .clone(),
        ),
    })
}

/// Parses scenario TOML; syntax errors and unknown keys name the line and column.
pub fn parse_scenario(text: &str, path: &Path) -> Result<Scenario> {
    crate::input::parse_toml(text, path)
}

/// A scenario as a recording stores it. Recordings write every key, so a key missing from one
/// was made by a program from before the key existed, and gets that program's behaviour, not
/// today's default: no posture preference (`network.posture_time_s` = 0), the `turn-and-drive`
/// platform mapping, and a start heading along the task's line (issue 10 changed all three),
/// and the chapter's multiplicative network form (`network.form`, issue 28).
pub(crate) fn parse_recorded_scenario(text: &str, path: &Path) -> Result<Scenario> {
    // Errors are reported against the text as written.
    let scenario = parse_scenario(text, path)?;
    let Ok(mut table) = text.parse::<toml::Table>() else {
        return Ok(scenario);
    };
    let mut changed = false;
    let mut default_in = |section: &str, key: &str, value: toml::Value| {
        if let Some(toml::Value::Table(t)) = table.get_mut(section) {
            if !t.contains_key(key) {
                t.insert(key.into(), value);
                changed = true;
            }
        }
    };
    default_in("network", "posture_time_s", toml::Value::Float(0.0));
    default_in("network", "form", toml::Value::String("chapter".into()));
    default_in(
        "platform_controller",
        "mapping",
        toml::Value::String("turn-and-drive".into()),
    );
    // Recordings from before issue 20 hold lines only.
    let [x0, y0, _] = scenario.task.start_m();
    let [x1, y1, _] = scenario.task.goal_m();
    default_in(
        "initial",
        "heading_rad",
        toml::Value::Float(crate::math::atan2(y1 - y0, x1 - x0)),
    );
    if !changed {
        return Ok(scenario);
    }
    crate::input::parse_toml(&toml::to_string(&table).expect("a parsed table serialises"), path)
}

/// Every scenario, with all defaults written out: what a recording stores.
pub fn to_toml(scenario: &Scenario) -> String {
    let mut written = scenario.clone();
    written.task = scenario.task.written_out();
    toml::to_string(&written).expect("a scenario always serialises")
}
