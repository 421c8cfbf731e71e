//! The training settings of `bench lattice`, dataset by dataset: the command's flags, with
//! `--for WHICH:KEY=VALUE,...` changing some of them for the datasets it selects (by the shading
//! their `meta.json` records, or by name). The nightly uses it to train emission-only objects,
//! which have no view dependence to learn, at SH degree 0 and longer than lit ones.
//!
//! Pure: the caller reads `meta.json` (`inputs::shading`).

use std::fmt;

/// How a dataset's object was shaded, as `tools/lattice_dataset.py` records it in `meta.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shading {
    /// Emission only: the colour of a surface point is the same from every direction.
    Emission,
    /// Lit: shading that depends on the view and on the surface's orientation.
    Lit,
}

impl Shading {
    pub fn parse(text: &str) -> Option<Shading> {
        match text {
            "emission" => Some(Shading::Emission),
            "lit" => Some(Shading::Lit),
            _ => None,
        }
    }

    pub fn key(self) -> &'static str {
        match self {
            Shading::Emission => "emission",
            Shading::Lit => "lit",
        }
    }
}

/// The options training takes from `bench lattice`, for one dataset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Training {
    pub iterations: u32,
    pub aniso_weight: f32,
    pub aniso_ratio: f32,
    pub seed: u64,
    pub init_count: usize,
    pub max_gaussians: usize,
    pub densify_threshold: f32,
    pub sh_degree: u32,
}

/// One setting of `--for`, typed and checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setting {
    Iterations(u32),
    AnisoWeight(f32),
    AnisoRatio(f32),
    Seed(u64),
    InitCount(usize),
    MaxGaussians(usize),
    DensifyThreshold(f32),
    ShDegree(u32),
}

/// The keys `--for` accepts: the names of the command's training flags.
pub const KEYS: [&str; 8] = [
    "iterations",
    "aniso-weight",
    "aniso-ratio",
    "seed",
    "init-count",
    "max-gaussians",
    "densify-threshold",
    "sh-degree",
];

/// Which datasets an override applies to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Which {
    Shading(Shading),
    /// A dataset by its name in the report (its folder's name).
    Named(String),
}

impl fmt::Display for Which {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Which::Shading(s) => f.write_str(s.key()),
            Which::Named(n) => f.write_str(n),
        }
    }
}

/// One `--for`: settings for the datasets it selects.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub which: Which,
    pub settings: Vec<Setting>,
    /// As given, for the report.
    pub text: String,
}

impl Override {
    /// Parses `WHICH:KEY=VALUE,...`: WHICH is `emission`, `lit` or a dataset's name, each KEY
    /// one of [`KEYS`].
    pub fn parse(text: &str) -> Result<Override, String> {
        let usage = "give WHICH:KEY=VALUE,... with WHICH `emission`, `lit` or a dataset's name, \
                     e.g. emission:sh-degree=0,iterations=12000";
        let Some((which, list)) = text.split_once(':') else {
            return Err(format!("`{text}` has no `:`; {usage}"));
        };
        let which = match which.trim() {
            "" => return Err(format!("`{text}` names no datasets before `:`; {usage}")),
            w => Shading::parse(w).map_or_else(|| Which::Named(w.to_string()), Which::Shading),
        };
        let mut settings = Vec::new();
        for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let Some((key, value)) = item.split_once('=') else {
                return Err(format!("`{item}` is not KEY=VALUE; {usage}"));
            };
            settings.push(parse_setting(key.trim(), value.trim())?);
        }
        if settings.is_empty() {
            return Err(format!("`{text}` sets nothing; {usage}"));
        }
        Ok(Override { which, settings, text: text.to_string() })
    }

    fn selects(&self, name: &str, shading: Option<Shading>) -> bool {
        match &self.which {
            Which::Shading(s) => shading == Some(*s),
            Which::Named(n) => n == name,
        }
    }
}

fn parse_setting(key: &str, value: &str) -> Result<Setting, String> {
    let number = |what: &str| format!("{key}={value}: `{value}` is not {what}");
    let whole = || value.parse::<u64>().map_err(|_| number("a whole number"));
    let real =
        || value.parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| number("a number"));
    let at_least_one = |n: u64| {
        if n == 0 { Err(format!("{key}={value}: must be at least 1")) } else { Ok(n) }
    };
    Ok(match key {
        "iterations" => Setting::Iterations(
            u32::try_from(at_least_one(whole()?)?).map_err(|_| number("an iteration count"))?,
        ),
        "aniso-weight" => match real()? {
            v if v >= 0.0 => Setting::AnisoWeight(v),
            _ => return Err(format!("{key}={value}: must be a number ≥ 0")),
        },
        "aniso-ratio" => match real()? {
            v if v >= 1.0 => Setting::AnisoRatio(v),
            _ => return Err(format!("{key}={value}: must be a number ≥ 1")),
        },
        "seed" => Setting::Seed(whole()?),
        "init-count" => Setting::InitCount(at_least_one(whole()?)? as usize),
        "max-gaussians" => Setting::MaxGaussians(at_least_one(whole()?)? as usize),
        "densify-threshold" => match real()? {
            v if v > 0.0 => Setting::DensifyThreshold(v),
            _ => return Err(format!("{key}={value}: must be a number above 0 (3DGS: 0.0002)")),
        },
        "sh-degree" => match whole()? {
            d @ 0..=3 => Setting::ShDegree(d as u32),
            _ => return Err(format!("{key}={value}: the SH degree is 0, 1, 2 or 3")),
        },
        _ => {
            let hint = crate::spec::errors::nearest(key, KEYS)
                .map_or_else(String::new, |k| format!("did you mean `{k}`? "));
            return Err(format!(
                "`{key}` is not a training setting; {hint}the settings are {}",
                KEYS.join(", ")
            ));
        }
    })
}

impl Training {
    fn set(&mut self, setting: Setting) {
        match setting {
            Setting::Iterations(v) => self.iterations = v,
            Setting::AnisoWeight(v) => self.aniso_weight = v,
            Setting::AnisoRatio(v) => self.aniso_ratio = v,
            Setting::Seed(v) => self.seed = v,
            Setting::InitCount(v) => self.init_count = v,
            Setting::MaxGaussians(v) => self.max_gaussians = v,
            Setting::DensifyThreshold(v) => self.densify_threshold = v,
            Setting::ShDegree(v) => self.sh_degree = v,
        }
    }

    /// The settings of the dataset `name` of this shading: these, then every override by shading
    /// and then every override by name, each in the order given (a later one wins).
    pub fn for_dataset(
        &self,
        overrides: &[Override],
        name: &str,
        shading: Option<Shading>,
    ) -> Training {
        let mut training = *self;
        let by_shading = overrides.iter().filter(|o| matches!(o.which, Which::Shading(_)));
        let by_name = overrides.iter().filter(|o| matches!(o.which, Which::Named(_)));
        for o in by_shading.chain(by_name).filter(|o| o.selects(name, shading)) {
            for &s in &o.settings {
                training.set(s);
            }
        }
        training
    }

    /// What differs from `base`, as `key=value` pairs in the order of [`KEYS`].
    pub fn differences(&self, base: &Training) -> Vec<String> {
        let pairs = |t: &Training| {
            [
                t.iterations.to_string(),
                t.aniso_weight.to_string(),
                t.aniso_ratio.to_string(),
                t.seed.to_string(),
                t.init_count.to_string(),
                t.max_gaussians.to_string(),
                t.densify_threshold.to_string(),
                t.sh_degree.to_string(),
            ]
        };
        KEYS.iter()
            .zip(pairs(self).into_iter().zip(pairs(base)))
            .filter(|(_, (mine, theirs))| mine != theirs)
            .map(|(key, (mine, _))| format!("{key}={mine}"))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Training {
        Training {
            iterations: 3000,
            aniso_weight: 0.0,
            aniso_ratio: 3.0,
            seed: 0,
            init_count: 100_000,
            max_gaussians: 1_000_000,
            densify_threshold: 0.0002,
            sh_degree: 3,
        }
    }

    #[test]
    fn an_override_applies_to_the_datasets_it_selects_and_a_name_wins_over_a_shading() {
        let overrides = [
            Override::parse("knot:iterations=500").unwrap(),
            Override::parse("emission:sh-degree=0,iterations=12000").unwrap(),
        ];
        let b = base();
        let suzanne = b.for_dataset(&overrides, "suzanne", Some(Shading::Emission));
        assert_eq!((suzanne.sh_degree, suzanne.iterations), (0, 12000));
        // By name after by shading, though given first.
        let knot = b.for_dataset(&overrides, "knot", Some(Shading::Emission));
        assert_eq!((knot.sh_degree, knot.iterations), (0, 500));
        assert_eq!(b.for_dataset(&overrides, "knot-lit", Some(Shading::Lit)), b);
        // Without a meta.json no shading selects it.
        assert_eq!(b.for_dataset(&overrides, "spring", None), b);
        assert_eq!(suzanne.differences(&b), ["iterations=12000", "sh-degree=0"]);
        assert!(b.differences(&b).is_empty());
    }

    #[test]
    fn every_key_parses_to_its_setting_and_sets_its_field() {
        let text = "lit:iterations=7,aniso-weight=0.5,aniso-ratio=2,seed=9,init-count=11,\
                    max-gaussians=13,densify-threshold=0.001,sh-degree=1";
        let o = Override::parse(text).unwrap();
        assert_eq!(o.which, Which::Shading(Shading::Lit));
        assert_eq!(o.settings.len(), KEYS.len());
        let t = base().for_dataset(&[o], "x", Some(Shading::Lit));
        let want = Training {
            iterations: 7,
            aniso_weight: 0.5,
            aniso_ratio: 2.0,
            seed: 9,
            init_count: 11,
            max_gaussians: 13,
            densify_threshold: 0.001,
            sh_degree: 1,
        };
        assert_eq!(t, want);
        assert_eq!(t.differences(&base()).len(), KEYS.len());
    }

    #[test]
    fn mistakes_are_refused_with_what_to_give() {
        let error = |s: &str| Override::parse(s).unwrap_err();
        assert!(error("emission").contains("no `:`"));
        assert!(error(":iterations=3").contains("names no datasets"));
        assert!(error("lit:").contains("sets nothing"));
        assert!(error("lit:iterations").contains("not KEY=VALUE"));
        assert!(error("lit:iteration=5").contains("did you mean `iterations`?"));
        assert!(error("lit:sh-degree=4").contains("0, 1, 2 or 3"));
        assert!(error("lit:iterations=0").contains("at least 1"));
        assert!(error("lit:iterations=5000000000").contains("iteration count"));
        assert!(error("lit:aniso-ratio=0.5").contains("≥ 1"));
        assert!(error("lit:aniso-weight=nan").contains("not a number"));
        assert!(error("lit:densify-threshold=0").contains("above 0"));
        assert!(error("lit:seed=-1").contains("whole number"));
    }
}
