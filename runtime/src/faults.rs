//! What a fault test injects into a node's received streams (`--inject-faults`): the spec, parsed
//! and checked here; the injector that applies it to a subscriber is the bus's.

use std::str::FromStr;

/// What to inject: `drop=0.02,reorder=0.02,seed=7,keys=estimate` (every field optional;
/// `keys` limits injection to the streams whose key contains that text).
#[derive(Debug, Clone, PartialEq)]
pub struct Faults {
    pub drop: f64,
    pub reorder: f64,
    pub seed: u64,
    pub keys: Option<String>,
}

impl FromStr for Faults {
    type Err = String;

    fn from_str(spec: &str) -> Result<Self, String> {
        let mut faults = Faults {
            drop: 0.0,
            reorder: 0.0,
            seed: 1,
            keys: None,
        };
        for item in spec.split(',').filter(|s| !s.is_empty()) {
            let (name, value) = item
                .split_once('=')
                .ok_or_else(|| format!("{item:?}: expected name=value"))?;
            let probability = |v: &str| -> Result<f64, String> {
                match v.parse::<f64>() {
                    Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
                    _ => Err(format!("{name}: {v:?} is not a probability in [0, 1]")),
                }
            };
            match name {
                "drop" => faults.drop = probability(value)?,
                "reorder" => faults.reorder = probability(value)?,
                "seed" => {
                    faults.seed = value
                        .parse()
                        .map_err(|_| format!("seed: {value:?} is not an unsigned integer"))?;
                }
                "keys" => faults.keys = Some(value.to_string()),
                other => {
                    return Err(format!(
                        "{other}: unknown; expected drop, reorder, seed or keys"
                    ))
                }
            }
        }
        Ok(faults)
    }
}

impl Faults {
    /// Whether the stream of `key` gets faults.
    pub fn applies_to(&self, key: &str) -> bool {
        self.keys.as_deref().is_none_or(|k| key.contains(k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_parses_and_names_bad_fields() {
        let f: Faults = "drop=0.1,reorder=0.05,seed=3,keys=estimate"
            .parse()
            .unwrap();
        assert_eq!(
            f,
            Faults {
                drop: 0.1,
                reorder: 0.05,
                seed: 3,
                keys: Some("estimate".into())
            }
        );
        assert!(f.applies_to("panto/r0/observer/estimate"));
        assert!(!f.applies_to("panto/r0/plant/sensors"));
        for (bad, field) in [
            ("drop=2", "drop"),
            ("reorder=x", "reorder"),
            ("seed=-1", "seed"),
            ("loss=0.1", "loss"),
            ("drop", "name=value"),
        ] {
            let e = bad.parse::<Faults>().unwrap_err();
            assert!(e.contains(field), "{bad}: {e}");
        }
    }
}
