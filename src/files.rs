//! Reading the files a user names (configurations, sweep specs, checkpoints) so that a path
//! to something that is not a file of bounded size is an error, not a read that never ends:
//! `--config /dev/zero` grew to gigabytes, and a checkpoint linked to `/dev/zero` met the
//! OOM killer.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

/// The largest configuration or sweep spec read (TOML written by people is kilobytes).
pub const MAX_TEXT_BYTES: u64 = 16 << 20;

/// The bytes of the regular file at `path` (links followed); a folder, device, pipe or socket
/// is an `InvalidInput` error, and so is a file longer than `limit` bytes.
pub fn read_regular(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let file = File::open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a regular file (a folder, device, pipe or socket)",
        ));
    }
    if meta.len() > limit {
        return Err(too_long(limit));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // The file may grow after `metadata`: read one byte past the bound to see it.
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(too_long(limit));
    }
    Ok(bytes)
}

/// [`read_regular`] bounded by [`MAX_TEXT_BYTES`], as UTF-8 text.
pub fn read_text(path: &Path) -> io::Result<String> {
    String::from_utf8(read_regular(path, MAX_TEXT_BYTES)?)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "not UTF-8 text"))
}

/// `text` with its middle left out past `keep` characters (three quarters of them kept from
/// the start, a quarter from the end), for quoting what a user gave in an error message: a
/// value can be megabytes long.
pub(crate) fn clipped(text: &str, keep: usize) -> String {
    let chars: Vec<char> = text.chars().collect();
    if chars.len() <= keep {
        return text.to_string();
    }
    let (head, tail) = (keep * 3 / 4, keep / 4);
    let middle = chars.len() - head - tail;
    let part = |cs: &[char]| cs.iter().collect::<String>();
    format!(
        "{} … ({middle} characters) … {}",
        part(&chars[..head]),
        part(&chars[chars.len() - tail..])
    )
}

/// The lines of `text` with their 1-based numbers, each without its `\n` (or `\r\n`), and
/// whether a last line without a newline was left out: a CSV that a run is still appending to
/// (or one killed mid-write) can be read in the middle of a line, and that piece is not a row.
/// `oac2 plot`, `report` and `verify-run` read `metrics.csv` through it.
pub(crate) fn whole_lines(text: &str) -> (Vec<(usize, &str)>, bool) {
    let cut = !text.is_empty() && !text.ends_with('\n');
    let lines = text
        .split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .map(|l| l.trim_end_matches('\n').trim_end_matches('\r'))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .collect();
    (lines, cut)
}

fn too_long(limit: u64) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("longer than {limit} bytes"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_lines_leave_out_a_last_line_without_its_newline() {
        assert_eq!(
            whole_lines("a,b\r\n1,2\n\n3,4\n"),
            (vec![(1, "a,b"), (2, "1,2"), (3, ""), (4, "3,4")], false)
        );
        assert_eq!(
            whole_lines("a,b\n1,2\n3,"),
            (vec![(1, "a,b"), (2, "1,2")], true)
        );
        assert_eq!(whole_lines("a,b"), (vec![], true));
        assert_eq!(whole_lines(""), (vec![], false));
    }

    #[test]
    fn clipped_keeps_short_text_and_both_ends_of_long_text() {
        assert_eq!(clipped("short", 8), "short");
        assert_eq!(clipped("exactly8", 8), "exactly8");
        let long = format!("{}{}", "a".repeat(1000), "zz");
        let c = clipped(&long, 8);
        assert_eq!(c, "aaaaaa … (994 characters) … zz");
        // Characters, not bytes: no multi-byte character is cut.
        assert_eq!(clipped("ééééééééééé", 4), "ééé … (7 characters) … é");
    }

    #[test]
    fn devices_folders_and_long_files_are_errors() {
        for path in ["/dev/zero", "/dev/null", "/"] {
            let e = read_regular(Path::new(path), 1 << 20).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{path}: {e}");
        }
        let dir = std::env::temp_dir().join(format!("oac2-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("t.toml");
        std::fs::write(&f, "a = 1\n").unwrap();
        assert_eq!(read_text(&f).unwrap(), "a = 1\n");
        assert_eq!(read_regular(&f, 6).unwrap().len(), 6);
        assert_eq!(
            read_regular(&f, 5).unwrap_err().kind(),
            io::ErrorKind::InvalidInput
        );
        std::fs::write(&f, [0xff, 0xfe]).unwrap();
        assert_eq!(
            read_text(&f).unwrap_err().kind(),
            io::ErrorKind::InvalidData
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
