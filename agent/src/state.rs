//! What a host agent writes, and how: its state folder (outside /tmp by default, 0700, never
//! through a symlink), each launch's files (0600, never through a symlink), the nodes' logs
//! (rotated at a size) and the lines read from a node (cut before they are buffered whole).

use std::fs::{DirBuilder, File, OpenOptions};
use std::io::{BufRead, Write};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// A node's `<node>.log` is moved to `<node>.log.1` (replacing the one before) at this size.
pub const LOG_ROTATE_BYTES: u64 = 8 * 1024 * 1024;

/// The agent's state folder when none is given: systemd's `StateDirectory=` (it sets
/// `$STATE_DIRECTORY`), else `$XDG_STATE_HOME/pantograph/agent-<host>`, else
/// `~/.local/state/pantograph/agent-<host>`. Never a folder under /tmp, whose names anyone can
/// take first.
pub fn default_dir(host: &str) -> Result<PathBuf, String> {
    let var = |name: &str| {
        std::env::var_os(name)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(dir) = var("STATE_DIRECTORY") {
        // systemd may list several, separated by ':'; the first is this unit's own.
        let first = dir
            .to_string_lossy()
            .split(':')
            .next()
            .unwrap_or_default()
            .to_string();
        return Ok(PathBuf::from(first));
    }
    let base = var("XDG_STATE_HOME")
        .or_else(|| var("HOME").map(|h| h.join(".local/state")))
        .ok_or(
            "--state-dir: no $STATE_DIRECTORY, $XDG_STATE_HOME or $HOME to put it in; give one",
        )?;
    Ok(base.join("pantograph").join(format!("agent-{host}")))
}

/// Creates `dir` (and its parents) if it is missing, then checks that it is a folder of this
/// user's, not a symlink, and makes it 0700. Refuses a symlink or another user's folder.
pub fn private_dir(dir: &Path) -> std::io::Result<()> {
    let refuse = |what: String| {
        Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            what,
        ))
    };
    match std::fs::symlink_metadata(dir) {
        Ok(meta) if meta.file_type().is_symlink() => {
            return refuse(format!(
                "{}: is a symlink; refusing to write through it",
                dir.display()
            ))
        }
        Ok(meta) if !meta.is_dir() => return refuse(format!("{}: not a folder", dir.display())),
        Ok(_) => {}
        Err(_) => DirBuilder::new().recursive(true).mode(0o700).create(dir)?,
    }
    let meta = std::fs::symlink_metadata(dir)?;
    if meta.file_type().is_symlink() || !meta.is_dir() {
        return refuse(format!("{}: not a folder of its own", dir.display()));
    }
    // Only its owner may change its mode: another user's folder fails here.
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("{}: making it private (0700): {e}", dir.display()),
        )
    })
}

/// Opens `path` for writing without following a symlink there (`O_NOFOLLOW`), created 0600.
fn open_private(path: &Path, append: bool) -> std::io::Result<File> {
    let mut options = OpenOptions::new();
    options
        .create(true)
        .mode(0o600)
        .custom_flags(nix::libc::O_NOFOLLOW);
    if append {
        options.append(true);
    } else {
        options.write(true).truncate(true);
    }
    options.open(path).map_err(|e| {
        if e.raw_os_error() == Some(nix::libc::ELOOP) {
            std::io::Error::new(
                std::io::ErrorKind::PermissionDenied,
                format!(
                    "{}: is a symlink; refusing to write through it",
                    path.display()
                ),
            )
        } else {
            e
        }
    })
}

/// Writes `bytes` to `path` (0600), never through a symlink.
pub fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    open_private(path, false)?.write_all(bytes)
}

/// A node's log file, moved aside to `<name>.1` once it reaches its size limit.
#[derive(Debug)]
pub struct RotatingLog {
    path: PathBuf,
    file: Option<File>,
    written: u64,
    limit: u64,
}

impl RotatingLog {
    /// Appends to `path` (0600, never through a symlink), rotated at [`LOG_ROTATE_BYTES`].
    pub fn open(path: PathBuf) -> std::io::Result<RotatingLog> {
        RotatingLog::with_limit(path, LOG_ROTATE_BYTES)
    }

    pub fn with_limit(path: PathBuf, limit: u64) -> std::io::Result<RotatingLog> {
        let file = open_private(&path, true)?;
        let written = file.metadata().map_or(0, |m| m.len());
        Ok(RotatingLog {
            path,
            file: Some(file),
            written,
            limit,
        })
    }

    /// Appends one line, rotating first when it would pass the limit. A failure to write is
    /// dropped: the ring keeps the lines for `pantograph logs` either way.
    pub fn write_line(&mut self, line: &[u8]) {
        if self.written > 0 && self.written + line.len() as u64 > self.limit {
            self.rotate();
        }
        if let Some(file) = &mut self.file {
            if file.write_all(line).is_ok() {
                self.written += line.len() as u64;
            }
        }
    }

    fn rotate(&mut self) {
        self.file = None;
        let mut old = self.path.clone().into_os_string();
        old.push(".1");
        let _ = std::fs::rename(&self.path, &old);
        self.file = open_private(&self.path, true).ok();
        self.written = 0;
    }
}

/// Reads one line of at most `max` bytes into `line` (cleared first): a longer line is cut
/// there and the rest of it skipped without being kept, so a node that prints without
/// newlines costs `max` bytes, not its whole output. Returns false at the end of the stream.
pub fn read_bounded_line(
    reader: &mut impl BufRead,
    line: &mut Vec<u8>,
    max: usize,
) -> std::io::Result<bool> {
    line.clear();
    let mut read_any = false;
    let mut cut = false;
    loop {
        let buf = match reader.fill_buf() {
            Ok(buf) => buf,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if buf.is_empty() {
            return Ok(read_any);
        }
        read_any = true;
        let (chunk, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (&buf[..=i], true),
            None => (buf, false),
        };
        let room = max.saturating_sub(line.len());
        line.extend_from_slice(&chunk[..chunk.len().min(room)]);
        cut |= chunk.len() > room;
        let used = chunk.len();
        reader.consume(used);
        if done {
            if cut && line.last() != Some(&b'\n') {
                line.extend_from_slice(b" [cut]\n");
            }
            return Ok(true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("panto-state-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn the_default_state_folder_is_never_under_tmp() {
        let dir = default_dir("robot-pc").unwrap();
        assert!(!dir.starts_with(std::env::temp_dir()), "{}", dir.display());
        assert!(!dir.starts_with("/tmp"), "{}", dir.display());
    }

    #[test]
    fn a_private_folder_is_0700_and_never_a_symlink() {
        let dir = scratch("private");
        private_dir(&dir.join("a/b")).unwrap();
        let mode = std::fs::metadata(dir.join("a/b"))
            .unwrap()
            .permissions()
            .mode()
            & 0o777;
        assert_eq!(mode, 0o700);
        let target = scratch("private-target");
        std::fs::create_dir_all(&target).unwrap();
        std::os::unix::fs::symlink(&target, dir.join("link")).unwrap();
        let e = private_dir(&dir.join("link")).unwrap_err();
        assert!(e.to_string().contains("symlink"), "{e}");
        // A file is never written through a symlink either.
        std::os::unix::fs::symlink(target.join("victim"), dir.join("a/b/robot.toml")).unwrap();
        let e = write_private(&dir.join("a/b/robot.toml"), b"x").unwrap_err();
        assert!(e.to_string().contains("symlink"), "{e}");
        assert!(!target.join("victim").exists());
    }

    #[test]
    fn a_log_is_rotated_at_its_size() {
        let dir = scratch("rotate");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("controller.log");
        let mut log = RotatingLog::with_limit(path.clone(), 100).unwrap();
        for i in 0..30 {
            log.write_line(format!("line {i:02}\n").as_bytes());
        }
        let now = std::fs::read_to_string(&path).unwrap();
        let before = std::fs::read_to_string(dir.join("controller.log.1")).unwrap();
        assert!(
            now.len() <= 100 && before.len() <= 100,
            "{now:?} {before:?}"
        );
        assert!(now.ends_with("line 29\n"), "{now}");
        assert!(std::fs::read_dir(&dir).unwrap().count() == 2);
    }

    #[test]
    fn a_line_is_cut_before_it_is_buffered_whole() {
        let long = "x".repeat(100_000);
        let text = format!("short\n{long}\nnext\nlast without newline");
        let mut reader = std::io::BufReader::with_capacity(64, text.as_bytes());
        let mut line = Vec::new();
        let mut lines = Vec::new();
        while read_bounded_line(&mut reader, &mut line, 16).unwrap() {
            assert!(line.len() <= 16 + " [cut]\n".len(), "{}", line.len());
            lines.push(String::from_utf8_lossy(&line).into_owned());
        }
        assert_eq!(
            lines,
            [
                "short\n",
                "xxxxxxxxxxxxxxxx [cut]\n",
                "next\n",
                "last without new"
            ]
        );
    }
}
