//! TOML config files for the `psm` CLI (`--config FILE.toml`): keys are the long flags.
//!
//! A file holds `key = value` pairs whose keys are long flags without the dashes (`env =
//! "open8"`, `k = 32`, `slip = 0.2`, `json = true`) and optional sections named after
//! subcommands (`[train]`, `[eval]`). Top-level keys apply to every subcommand that has the
//! flag, so one file can serve a whole workflow; a section's keys apply to its subcommand only
//! and override the top level. A key that no subcommand (or not the section's subcommand) has,
//! a value of the wrong type or one the flag rejects is an error naming the file and its line.
//!
//! The file is merged by turning its pairs into `--key=value` arguments placed before the
//! user's own. A file's key is dropped when the user gives the same flag (so a list on the
//! command line replaces the file's list instead of extending it) or one that conflicts with it
//! (a file's `env` yields to `--map`).

use clap::{error::ErrorKind, Arg, ArgAction, Command};
use psm_train::data::transitions::{line_of, parse_toml};
use std::collections::BTreeMap;
use std::ffi::{OsStr, OsString};
use std::fmt;
use std::path::{Path, PathBuf};
use toml::de::DeValue;

/// The id of the flag that names a config file.
pub const CONFIG_FLAG: &str = "config";

/// A config file that cannot be used, with the line at fault when there is one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// The config file.
    pub file: PathBuf,
    /// The 1-based line of the offending key or value.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(
                f,
                "config file {}, line {line}: {}",
                self.file.display(),
                self.message
            ),
            None => write!(f, "config file {}: {}", self.file.display(), self.message),
        }
    }
}

impl std::error::Error for ConfigError {}

/// One `key = value` of the file, already turned into command-line form (an array gives one
/// flag per element).
struct Entry {
    line: usize,
    args: Vec<OsString>,
}

/// Reads the `--config FILE` named in `args` (the full command line, program name first) and
/// returns the command line with the file's flags inserted after the subcommand's name.
///
/// Without a `--config` flag (or without a recognizable subcommand) `args` is returned as it
/// is, so that clap reports any usage error itself.
pub fn expand(cli: &Command, args: Vec<OsString>) -> Result<Vec<OsString>, ConfigError> {
    let Some(sub_at) = args
        .iter()
        .skip(1)
        .position(|a| !a.to_string_lossy().starts_with('-'))
        .map(|i| i + 1)
    else {
        return Ok(args);
    };
    let name = args[sub_at].to_string_lossy().into_owned();
    if cli.find_subcommand(&name).is_none() {
        return Ok(args);
    }
    let user = &args[sub_at + 1..];
    let Some(file) = config_path(user) else {
        return Ok(args);
    };
    let text = std::fs::read_to_string(&file).map_err(|e| ConfigError {
        file: file.clone(),
        line: None,
        message: format!("cannot read it: {e}"),
    })?;
    let inserted = merge(cli, &name, &file, &text, user)?;
    let mut out = args[..=sub_at].to_vec();
    out.extend(inserted);
    out.extend(user.iter().cloned());
    Ok(out)
}

/// The value of the last `--config FILE` or `--config=FILE` before a `--`.
fn config_path(user: &[OsString]) -> Option<PathBuf> {
    let flag = format!("--{CONFIG_FLAG}");
    let mut found = None;
    let mut tokens = user.iter().take_while(|a| *a != "--");
    while let Some(token) = tokens.next() {
        let text = token.to_string_lossy();
        if text == flag {
            found = tokens.next().map(PathBuf::from);
        } else if let Some(value) = text.strip_prefix(&format!("{flag}=")) {
            found = Some(PathBuf::from(value));
        }
    }
    found
}

/// The long flags the user typed (`--name` or `--name=value`), before a `--`.
fn user_flags(user: &[OsString]) -> Vec<String> {
    user.iter()
        .take_while(|a| *a != "--")
        .filter_map(|a| {
            let text = a.to_str()?.strip_prefix("--")?;
            Some(text.split('=').next().unwrap_or(text).to_string())
        })
        .collect()
}

/// The flags a config file may set for a subcommand: every long flag but `--config`,
/// `--help` and `--version`.
fn settable(sub: &Command) -> impl Iterator<Item = &Arg> {
    sub.get_arguments().filter(|a| {
        a.get_long()
            .is_some_and(|l| !matches!(l, CONFIG_FLAG | "help" | "version"))
    })
}

fn find_flag<'c>(sub: &'c Command, key: &str) -> Option<&'c Arg> {
    settable(sub).find(|a| a.get_long() == Some(key))
}

fn takes_no_value(arg: &Arg) -> bool {
    matches!(
        arg.get_action(),
        ArgAction::SetTrue | ArgAction::SetFalse | ArgAction::Count
    )
}

/// Whether a flag takes several values: repeatable, or a delimited list.
fn takes_many(arg: &Arg) -> bool {
    matches!(arg.get_action(), ArgAction::Append) || arg.get_value_delimiter().is_some()
}

/// Turns one TOML value into the `--key=value` arguments of `arg`, checked by the flag's own
/// value parser: none for a switch set to `false`, one per element for an array (accepted by
/// repeatable and list flags only).
fn to_args(
    sub: &Command,
    arg: &Arg,
    key: &str,
    value: &DeValue<'_>,
) -> Result<Vec<String>, String> {
    match value {
        DeValue::Array(items) if takes_many(arg) => items
            .iter()
            .map(|item| match item.get_ref() {
                DeValue::Array(_) | DeValue::Table(_) => Err(format!(
                    "key `{key}`: the array's elements must be strings, numbers or booleans"
                )),
                v => to_arg(sub, arg, key, v),
            })
            .filter_map(Result::transpose)
            .collect(),
        _ => Ok(to_arg(sub, arg, key, value)?.into_iter().collect()),
    }
}

/// Turns one scalar TOML value into the `--key=value` argument of `arg`, checked by the flag's
/// own value parser; `Ok(None)` for a flag set to `false`.
fn to_arg(
    sub: &Command,
    arg: &Arg,
    key: &str,
    value: &DeValue<'_>,
) -> Result<Option<String>, String> {
    let text = match value {
        DeValue::Boolean(b) if takes_no_value(arg) => {
            return Ok(b.then(|| format!("--{key}")));
        }
        _ if takes_no_value(arg) => {
            return Err(format!(
                "key `{key}` is a switch: write `{key} = true` or `{key} = false`"
            ))
        }
        DeValue::String(s) => s.to_string(),
        DeValue::Integer(i) => i128::from_str_radix(i.as_str(), i.radix())
            .map(|n| n.to_string())
            .map_err(|_| format!("key `{key}`: the integer {} is too large", i.as_str()))?,
        DeValue::Float(x) => {
            let raw = x.as_str().replace('_', "");
            raw.parse::<f64>().map_or(raw, |v| v.to_string())
        }
        DeValue::Boolean(b) => b.to_string(),
        DeValue::Datetime(_) | DeValue::Array(_) | DeValue::Table(_) => {
            return Err(format!(
                "key `{key}` must be a string, number or boolean, not {}",
                value.type_str()
            ))
        }
    };
    let flag = format!("--{key}={text}");
    let probe = sub
        .clone()
        .no_binary_name(true)
        .try_get_matches_from([OsStr::new(&flag)]);
    match probe {
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::InvalidValue | ErrorKind::ValueValidation
            ) =>
        {
            let rendered = e.to_string();
            let first = rendered.lines().next().unwrap_or_default();
            Err(format!(
                "key `{key}`: {}",
                first.strip_prefix("error: ").unwrap_or(first)
            ))
        }
        _ => Ok(Some(flag)),
    }
}

/// The arguments a config file's `text` adds to subcommand `name` of `cli`, given the user's
/// own arguments `user` (which override them); `file` only names the file in errors.
pub fn merge(
    cli: &Command,
    name: &str,
    file: &Path,
    text: &str,
    user: &[OsString],
) -> Result<Vec<OsString>, ConfigError> {
    let mut cli = cli.clone();
    cli.build();
    let error = |line: Option<usize>, message: String| ConfigError {
        file: file.to_path_buf(),
        line,
        message,
    };
    let table = parse_toml(text).map_err(|(line, message)| error(line, message))?;
    let sub = cli
        .find_subcommand(name)
        .ok_or_else(|| error(None, format!("`{name}` is not a subcommand")))?;
    let subcommands: Vec<&str> = cli.get_subcommands().map(Command::get_name).collect();
    let known = |sub: &Command| {
        let keys: Vec<&str> = settable(sub).filter_map(Arg::get_long).collect();
        keys.join(", ")
    };
    // Top level first, then the subcommand's own section, which overrides it.
    let mut chosen: BTreeMap<String, Entry> = BTreeMap::new();
    let mut sections = Vec::new();
    for (key, value) in table.get_ref().iter() {
        let line = line_of(text, key.span().start);
        let key = key.get_ref().as_ref();
        if let DeValue::Table(section) = value.get_ref() {
            let Some(owner) = cli.find_subcommand(key) else {
                return Err(error(
                    Some(line),
                    format!(
                        "unknown section [{key}]; sections are named after subcommands ({})",
                        subcommands.join(", ")
                    ),
                ));
            };
            sections.push((owner, section));
            continue;
        }
        if key == CONFIG_FLAG {
            return Err(error(
                Some(line),
                "a config file cannot name another one".into(),
            ));
        }
        match find_flag(sub, key) {
            Some(arg) => {
                let flags = to_args(sub, arg, key, value.get_ref())
                    .map_err(|m| error(Some(line_of(text, value.span().start)), m))?;
                if !flags.is_empty() {
                    chosen.insert(
                        key.to_string(),
                        Entry {
                            line,
                            args: flags.into_iter().map(OsString::from).collect(),
                        },
                    );
                }
            }
            None if cli.get_subcommands().any(|s| find_flag(s, key).is_some()) => {}
            None => {
                return Err(error(
                    Some(line),
                    format!("unknown key `{key}`: no subcommand has a --{key} flag"),
                ))
            }
        }
    }
    for (owner, section) in sections {
        for (key, value) in section.iter() {
            let line = line_of(text, key.span().start);
            let key = key.get_ref().as_ref();
            let Some(arg) = find_flag(owner, key) else {
                return Err(error(
                    Some(line),
                    format!(
                        "unknown key `{key}` in [{}]; its keys are: {}",
                        owner.get_name(),
                        known(owner)
                    ),
                ));
            };
            let flags = to_args(owner, arg, key, value.get_ref())
                .map_err(|m| error(Some(line_of(text, value.span().start)), m))?;
            if owner.get_name() == name {
                if flags.is_empty() {
                    chosen.remove(key);
                } else {
                    chosen.insert(
                        key.to_string(),
                        Entry {
                            line,
                            args: flags.into_iter().map(OsString::from).collect(),
                        },
                    );
                }
            }
        }
    }
    // A key yields to the same or a conflicting flag on the command line (a list the user gives
    // replaces the file's rather than extending it); two conflicting keys are an error.
    let typed = user_flags(user);
    chosen.retain(|key, _| !typed.iter().any(|t| t == key));
    let conflicts = |key: &str| -> Vec<String> {
        find_flag(sub, key).map_or_else(Vec::new, |arg| {
            sub.get_arg_conflicts_with(arg)
                .into_iter()
                .filter_map(|a| a.get_long().map(str::to_string))
                .collect()
        })
    };
    chosen.retain(|key, _| !conflicts(key).iter().any(|c| typed.contains(c)));
    for (key, entry) in &chosen {
        if let Some(other) = conflicts(key).into_iter().find(|c| chosen.contains_key(c)) {
            return Err(error(
                Some(entry.line),
                format!("keys `{key}` and `{other}` cannot both be set"),
            ));
        }
    }
    let mut entries: Vec<Entry> = chosen.into_values().collect();
    entries.sort_by_key(|e| e.line);
    Ok(entries.into_iter().flat_map(|e| e.args).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{value_parser, Arg, ArgAction, Command};

    fn cli() -> Command {
        let common = |c: Command| {
            c.arg(
                Arg::new("seed")
                    .long("seed")
                    .value_parser(value_parser!(u64)),
            )
            .arg(Arg::new("config").long("config"))
        };
        Command::new("psm")
            .args_override_self(true)
            .subcommand(common(
                Command::new("train")
                    .arg(
                        Arg::new("env")
                            .long("env")
                            .conflicts_with("map")
                            .default_value("open8"),
                    )
                    .arg(Arg::new("map").long("map"))
                    .arg(Arg::new("k").long("k").value_parser(value_parser!(usize)))
                    .arg(
                        Arg::new("slip")
                            .long("slip")
                            .value_parser(value_parser!(f64)),
                    )
                    .arg(Arg::new("json").long("json").action(ArgAction::SetTrue))
                    .arg(Arg::new("add").long("add").action(ArgAction::Append))
                    .arg(
                        Arg::new("slips")
                            .long("slips")
                            .value_delimiter(',')
                            .value_parser(value_parser!(f64)),
                    ),
            ))
            .subcommand(common(
                Command::new("solve")
                    .arg(Arg::new("artifact").required(true))
                    .arg(Arg::new("task").long("task").required(true)),
            ))
    }

    fn os(args: &[&str]) -> Vec<OsString> {
        args.iter().map(OsString::from).collect()
    }

    fn merged(name: &str, text: &str, user: &[&str]) -> Result<Vec<String>, ConfigError> {
        merge(&cli(), name, Path::new("c.toml"), text, &os(user))
            .map(|v| v.into_iter().map(|a| a.into_string().unwrap()).collect())
    }

    #[test]
    fn arrays_become_one_flag_per_element_for_repeatable_and_list_flags() {
        let text = "add = [\"a.txt\", \"b.txt\"]\nslips = [0, 0.2]\n";
        assert_eq!(
            merged("train", text, &[]).unwrap(),
            ["--add=a.txt", "--add=b.txt", "--slips=0", "--slips=0.2"]
        );
    }

    #[test]
    fn keys_become_flags_and_sections_override_the_top_level() {
        let text = "env = \"maze\"\nk = 16\nslip = 2e-1\njson = true\nseed = 0x1f\n\n[train]\nk = 64\n\n[solve]\ntask = \"goal=1,1\"\n";
        assert_eq!(
            merged("train", text, &[]).unwrap(),
            ["--env=maze", "--slip=0.2", "--json", "--seed=31", "--k=64"]
        );
        // Top-level keys that `solve` lacks are skipped; its section applies.
        assert_eq!(
            merged("solve", text, &["x.psm"]).unwrap(),
            ["--seed=31", "--task=goal=1,1"]
        );
        assert_eq!(
            merged("train", "json = false\n", &[]).unwrap(),
            Vec::<String>::new()
        );
    }

    #[test]
    fn command_line_flags_win() {
        let mut cli = cli();
        let args = os(&["psm", "train", "--k=16", "--slip=0.1", "--k", "8"]);
        let m = cli.try_get_matches_from_mut(args).unwrap();
        let (_, m) = m.subcommand().unwrap();
        assert_eq!(m.get_one::<usize>("k"), Some(&8));
        assert_eq!(m.get_one::<f64>("slip"), Some(&0.1));
        // A file's key yields to a conflicting flag the user gave.
        assert_eq!(
            merged("train", "env = \"maze\"\nk = 16\n", &["--map", "m.txt"]).unwrap(),
            ["--k=16"]
        );
        assert_eq!(
            merged("train", "env = \"maze\"\n", &["--map=m.txt"]).unwrap(),
            Vec::<String>::new()
        );
        // A list on the command line replaces the file's list; other keys stay.
        assert_eq!(
            merged(
                "train",
                "slips = [0, 0.2]\nadd = [\"a\"]\nk = 4\n",
                &["--slips", "0"]
            )
            .unwrap(),
            ["--add=a", "--k=4"]
        );
        assert_eq!(
            merged("train", "add = [\"a\", \"b\"]\n", &["--add=c"]).unwrap(),
            Vec::<String>::new()
        );
    }

    #[test]
    fn errors_name_the_file_line_and_key() {
        let e = merged("train", "k = 16\nkk = 3\n", &[]).unwrap_err();
        assert_eq!(e.line, Some(2));
        assert_eq!(
            e.to_string(),
            "config file c.toml, line 2: unknown key `kk`: no subcommand has a --kk flag"
        );
        let e = merged("train", "\n\nk = \"many\"\n", &[]).unwrap_err();
        assert_eq!(e.line, Some(3));
        assert!(
            e.message.contains("`k`") && e.message.contains("many"),
            "{e}"
        );
        let e = merged("train", "slip = [1, 2]\n", &[]).unwrap_err();
        assert!(e.message.contains("array"), "{e}");
        let e = merged("train", "slips = [0.1, \"x\"]\n", &[]).unwrap_err();
        assert!(
            e.message.contains("`slips`") && e.message.contains('x'),
            "{e}"
        );
        let e = merged("train", "add = [[\"a\"]]\n", &[]).unwrap_err();
        assert!(e.message.contains("elements"), "{e}");
        let e = merged("train", "json = 1\n", &[]).unwrap_err();
        assert!(e.message.contains("switch"), "{e}");
        let e = merged("train", "[solve]\nenv = \"x\"\n", &[]).unwrap_err();
        assert_eq!(e.line, Some(2));
        assert!(
            e.message.contains("[solve]") && e.message.contains("task"),
            "{e}"
        );
        let e = merged("train", "[nope]\nk = 1\n", &[]).unwrap_err();
        assert_eq!((e.line, e.message.contains("[nope]")), (Some(1), true));
        let e = merged("train", "k = 1\nk = 2\n", &[]).unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        let e = merged("train", "k = \n", &[]).unwrap_err();
        assert!(e.message.starts_with("not valid TOML"), "{e}");
        let e = merged("train", "env = \"a\"\nmap = \"b\"\n", &[]).unwrap_err();
        assert!(e.message.contains("`env` and `map`"), "{e}");
        let e = merged("train", "config = \"other.toml\"\n", &[]).unwrap_err();
        assert_eq!(e.line, Some(1));
    }

    #[test]
    fn expand_inserts_the_file_after_the_subcommand() {
        let dir = std::env::temp_dir().join(format!("psm-config-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(&path, "k = 16\nseed = 3\n").unwrap();
        let flag = format!("--config={}", path.display());
        let args = expand(&cli(), os(&["psm", "train", &flag, "--k", "8"])).unwrap();
        assert_eq!(args, os(&["psm", "train", "--seed=3", &flag, "--k", "8"]));
        let untouched = os(&["psm", "train", "--k", "8"]);
        assert_eq!(expand(&cli(), untouched.clone()).unwrap(), untouched);
        let missing = dir.join("missing.toml");
        let e = expand(
            &cli(),
            os(&["psm", "train", "--config", missing.to_str().unwrap()]),
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("missing.toml") && e.line.is_none(),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
