//! Loading: a file parsed once into a patch (every key optional; unknown
//! keys and wrong types name the file, key and line), `extends` chains
//! applied base first, `--set KEY=VALUE` overrides, then one validation.

use super::sections::*;
use super::{ConfigError, RunConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// How many files an `extends` chain may hold: deeper is taken for a cycle.
pub const MAX_EXTENDS: usize = 8;

/// What one file says: the file it `extends` (relative to its folder) and the
/// keys it sets.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FilePatch {
    extends: Option<PathBuf>,
    physics: Option<PhysicsPatch>,
    task: Option<TaskPatch>,
    action: Option<ActionPatch>,
    reward: Option<RewardPatch>,
    reset: Option<ResetPatch>,
    target: Option<TargetPatch>,
    observation: Option<ObservationPatch>,
    robot: Option<RobotPatch>,
    sensing: Option<SensingPatch>,
    contact: Option<ContactPatch>,
    client: Option<ClientPatch>,
    grasp: Option<GraspPatch>,
    ppo: Option<PpoPatch>,
    baseline: Option<BaselinePatch>,
}

/// Keys of older rfsr versions and what replaced them: (key, dotted key,
/// advice).
const REPLACED: &[(&str, &str, &str)] = &[(
    "envs_per_worker",
    "ppo.envs_per_worker",
    "write `ppo.envs` (environments per update, all workers together; the workers split them)",
)];

/// Parses one file's text into its patch.
fn parse_patch(text: &str, path: Option<&Path>) -> Result<FilePatch, ConfigError> {
    toml::from_str(text).map_err(|e| {
        let message = e.to_string();
        for &(key, old, instead) in REPLACED {
            if message.contains(&format!("unknown field `{key}`")) {
                let at = e.span().map_or(0, |s| s.start).min(text.len());
                return ConfigError::Replaced {
                    path: path.map(Path::to_path_buf),
                    line: text[..at].matches('\n').count() + 1,
                    old,
                    instead,
                };
            }
        }
        ConfigError::Parse {
            path: path.map(Path::to_path_buf),
            message,
        }
    })
}

impl RunConfig {
    /// Parses TOML text (no `extends`) and validates it.
    pub fn from_toml_str(text: &str) -> Result<RunConfig, ConfigError> {
        let patch = parse_patch(text, None)?;
        if patch.extends.is_some() {
            return Err(ConfigError::Parse {
                path: None,
                message: "`extends` needs a config file (its path is relative to the file)".into(),
            });
        }
        let mut config = RunConfig::default();
        config.apply(patch, Path::new("."));
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML text, every key written (a run folder's
    /// `config.toml`). Not generic: the serializer of every section is
    /// compiled once, here, for all the crates that write configs.
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// Reads a config file: `extends = "other.toml"` starts from another file
    /// (relative to this one's folder, up to [`MAX_EXTENDS`] deep); `physics.urdf` is resolved
    /// against the folder of the file that names it (the default against this
    /// file's) and made absolute, so that a copy of the config (a run folder's
    /// `config.toml`) names the same robot wherever it lies.
    pub fn from_file(path: impl AsRef<Path>) -> Result<RunConfig, ConfigError> {
        RunConfig::from_file_with(path.as_ref(), &mut |file| {
            crate::fsio::read_bounded(file, crate::fsio::Limit::Config)
        })
    }

    /// As [`RunConfig::from_file`], with the files read by `read` (configs
    /// shipped inside a program, such as the Python package's, under a folder
    /// of their own that exists nowhere: `physics.urdf` then names a file of
    /// that folder too, for the caller to look up).
    pub fn from_file_with(
        path: &Path,
        read: &mut dyn FnMut(&Path) -> std::io::Result<String>,
    ) -> Result<RunConfig, ConfigError> {
        let mut chain = Vec::new();
        let mut next = Some(path.to_path_buf());
        while let Some(file) = next.take() {
            if chain.len() > MAX_EXTENDS {
                return Err(ConfigError::Parse {
                    path: Some(path.to_path_buf()),
                    message: format!(
                        "`extends` goes more than {MAX_EXTENDS} files deep (a cycle?) at {}",
                        file.display()
                    ),
                });
            }
            let text = read(&file).map_err(|source| ConfigError::Io {
                path: file.clone(),
                source,
            })?;
            let patch = parse_patch(&text, Some(&file))?;
            let dir = folder_of(&file);
            next = patch.extends.as_ref().map(|base| dir.join(base));
            chain.push((patch, dir));
        }
        let mut config = RunConfig::default();
        config.physics.urdf = chain[0].1.join(&config.physics.urdf);
        for (patch, dir) in chain.into_iter().rev() {
            config.apply(patch, &dir);
        }
        config.validate()?;
        if let Ok(full) = std::fs::canonicalize(&config.physics.urdf) {
            config.physics.urdf = full;
        }
        Ok(config)
    }

    /// Overrides what `patch` sets; a relative `physics.urdf` is taken relative
    /// to `dir` (the folder of the patch's file).
    fn apply(&mut self, patch: FilePatch, dir: &Path) {
        if let Some(mut p) = patch.physics {
            if let Some(urdf) = p.urdf.take() {
                self.physics.urdf = if urdf.is_relative() {
                    dir.join(urdf)
                } else {
                    urdf
                };
            }
            self.physics.apply(p);
        }
        macro_rules! apply {
            ($($s:ident),*) => {$(if let Some(p) = patch.$s {
                self.$s.apply(p);
            })*};
        }
        apply!(
            task,
            action,
            reward,
            reset,
            target,
            observation,
            robot,
            sensing,
            contact,
            client,
            grasp,
            ppo,
            baseline
        );
    }

    /// Sets one key, written as in a config file: `key` dotted
    /// (`target.spin_rate`), `value` TOML (`2.5`, `"high"`, `[0.1, 0.2]`; a
    /// bare word is taken as a string);
    /// the result is validated. A relative `physics.urdf` is taken relative
    /// to the working folder. Errors name the key, as a file's would.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), ConfigError> {
        let Some((section, field)) = key.split_once('.') else {
            return Err(ConfigError::Parse {
                path: None,
                message: format!("`{key}` is not a dotted key such as `target.spin_rate`"),
            });
        };
        // A bare word is a string (`high` for `"high"`), as on a command line.
        let bare = !value.is_empty()
            && value.chars().all(|c| c.is_ascii_alphabetic() || c == '_')
            && !matches!(value, "true" | "false" | "inf" | "nan");
        let value = if bare {
            format!("\"{value}\"")
        } else {
            value.to_string()
        };
        let text = format!("[{section}]\n{field} = {value}\n");
        let patch = parse_patch(&text, None).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: None,
                message: format!("`{key} = {value}`: {message}"),
            },
            other => other,
        })?;
        self.apply(patch, Path::new("."));
        self.validate()
    }
}

/// The folder of a config file, for the paths it names (`""` for a bare file
/// name is the current folder).
pub(super) fn folder_of(file: &Path) -> PathBuf {
    match file.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.to_path_buf(),
        _ => PathBuf::from("."),
    }
}
