//! Configurations from the command line: a preset or a TOML file (`proood train --config
//! tiny|sgn|FILE.toml`), then `--set key=value` for any field, by its dotted path
//! (`prototypes.min_quality=0.1`, `lift.image_features=all`, `backbone.levels[1].channels=48`).
//! A value is read as TOML (`true`, `0.3`, `[1, 2]`, `"all"`), and as a string when it is not
//! TOML; the result is checked like any config ([`ModelConfig::validate`]).

use std::path::Path;

use serde_json::Value;

use super::ModelConfig;
use crate::error::{Result, config_error};

impl ModelConfig {
    /// A preset (`tiny`, `sgn-dense`) by name, or the config in a `.toml` file.
    pub fn preset_or_file(name: &str) -> Result<ModelConfig> {
        if !(name.ends_with(".toml") || Path::new(name).is_file()) {
            return ModelConfig::preset(name);
        }
        let text = std::fs::read_to_string(name)
            .map_err(|e| config_error("--config", format!("{name}: {e}")))?;
        let cfg: ModelConfig = toml::from_str(&text).map_err(|e| {
            config_error("--config", format!("{name}: {}", e.to_string().trim_end()))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML (a starting point for a `--config FILE.toml`).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Sets the field at `key` (a dotted path, `[i]` for list items) to `value`.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let mut root =
            serde_json::to_value(&*self).map_err(|e| config_error(key, e.to_string()))?;
        let slot = field(&mut root, key)?;
        let parsed = parse_value(value);
        *slot = match (&*slot, parsed) {
            // An integer given for a float field stays a float.
            (Value::Number(n), Value::Number(v)) if n.is_f64() && !v.is_f64() => v
                .as_f64()
                .and_then(serde_json::Number::from_f64)
                .map_or(Value::Null, Value::Number),
            (_, v) => v,
        };
        let cfg: ModelConfig = serde_json::from_value(root)
            .map_err(|e| config_error(key, format!("{value:?} does not fit: {e}")))?;
        cfg.validate()?;
        *self = cfg;
        Ok(())
    }
}

/// The value at a dotted path, which must exist.
fn field<'v>(root: &'v mut Value, key: &str) -> Result<&'v mut Value> {
    let mut at = root;
    let mut path = String::new();
    for part in key.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, rest)) => {
                let i = rest
                    .strip_suffix(']')
                    .and_then(|i| i.parse::<usize>().ok())
                    .ok_or_else(|| {
                        config_error(key, format!("`{part}`: write a list item as name[N]"))
                    })?;
                (n, Some(i))
            }
            None => (part, None),
        };
        let Value::Object(map) = at else {
            return Err(config_error(key, format!("`{path}` has no fields")))?;
        };
        let names: Vec<String> = map.keys().cloned().collect();
        at = map.get_mut(name).ok_or_else(|| {
            config_error(
                key,
                format!(
                    "no field `{name}`{}; the fields there are {}",
                    if path.is_empty() {
                        String::new()
                    } else {
                        format!(" in `{path}`")
                    },
                    names.join(", ")
                ),
            )
        })?;
        path = if path.is_empty() {
            name.to_owned()
        } else {
            format!("{path}.{name}")
        };
        if let Some(i) = index {
            let Value::Array(items) = at else {
                return Err(config_error(key, format!("`{path}` is not a list")));
            };
            let n = items.len();
            at = items
                .get_mut(i)
                .ok_or_else(|| config_error(key, format!("`{path}` has {n} items")))?;
            path = format!("{path}[{i}]");
        }
    }
    Ok(at)
}

/// A TOML literal as JSON, or the text as a string.
fn parse_value(value: &str) -> Value {
    let doc = format!("v = {value}");
    match toml::from_str::<toml::Table>(&doc)
        .ok()
        .and_then(|t| t.get("v").cloned())
    {
        Some(v) => serde_json::to_value(v).unwrap_or(Value::String(value.to_owned())),
        None => Value::String(value.to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ImageFeatures;

    #[test]
    fn any_field_can_be_set_by_its_path_and_bad_paths_and_values_are_named() {
        let mut c = ModelConfig::tiny();
        c.set("prototypes.min_quality", "0.1").unwrap();
        assert_eq!(c.prototypes.min_quality, 0.1);
        c.set("loss.sem_scal_weight", "0").unwrap();
        assert_eq!(c.loss.sem_scal_weight, 0.0);
        c.set("lift.image_features", "all").unwrap();
        assert_eq!(c.lift.image_features, ImageFeatures::All);
        c.set("backbone.head_depth_hits", "true").unwrap();
        assert!(c.backbone.head_depth_hits);
        c.set("backbone.levels[1].channels", "48").unwrap();
        assert_eq!(c.backbone.levels[1].channels, 48);
        c.set("modules.pgtm", "false").unwrap();
        assert!(!c.modules.pgtm);
        let e = c
            .set("prototypes.min_qualty", "0.1")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no field `min_qualty` in `prototypes`") && e.contains("min_quality"),
            "{e}"
        );
        let e = c
            .set("backbone.levels[5].channels", "8")
            .unwrap_err()
            .to_string();
        assert!(e.contains("has 2 items"), "{e}");
        let e = c
            .set("lift.image_features", "some")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("lift.image_features") && e.contains("some"),
            "{e}"
        );
        let e = c
            .set("backbone.levels[0].channels", "8")
            .unwrap_err()
            .to_string();
        assert!(e.contains("feat_channels"), "{e}");
    }

    #[test]
    fn a_config_file_round_trips_through_toml() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.toml");
        std::fs::write(&p, ModelConfig::tiny().to_toml()).unwrap();
        assert_eq!(
            ModelConfig::preset_or_file(p.to_str().unwrap()).unwrap(),
            ModelConfig::tiny()
        );
        std::fs::write(
            &p,
            ModelConfig::tiny()
                .to_toml()
                .replace("feat_channels", "feat_chanels"),
        )
        .unwrap();
        let e = ModelConfig::preset_or_file(p.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("feat_chanels"), "{e}");
        assert!(ModelConfig::preset_or_file("huge").is_err());
    }
}
