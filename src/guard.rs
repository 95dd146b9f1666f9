//! Output safety: refuses, before any work, an output that would replace or land inside an input.
//! Consumes the files an input consists of ([`InputFiles`], reported by each volume reader and
//! gathered by the binaries) and the output paths; produces [`Error::OutputIsInput`] naming both.
//!
//! Files are compared by identity (device and inode of the file a path resolves to, symlinks
//! followed), never by name: `scan.nrrd`, `./scan.nrrd`, `/data/scan.nrrd`, a symlink to it and a
//! hard link of it are one file. A directory input (a DICOM series, a TIFF slice directory, an
//! OME-Zarr store) is protected as a whole: nothing may be written anywhere inside it, whether the
//! name exists yet or not (a new `.tif` would join the stack, a new file inside a Zarr store
//! becomes part of it).

use crate::{Error, Result};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Device and inode of the file a path resolves to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct FileId {
    dev: u64,
    ino: u64,
}

fn file_id(p: &Path) -> Option<FileId> {
    std::fs::metadata(p).ok().map(|m| FileId { dev: m.dev(), ino: m.ino() })
}

/// One path of an input with what it is, for the message ("the data file of scan.nhdr").
#[derive(Clone, Debug)]
struct Member {
    path: PathBuf,
    what: String,
}

/// The files and directories one or more inputs consist of.
#[derive(Clone, Debug, Default)]
pub struct InputFiles {
    files: Vec<Member>,
    dirs: Vec<Member>,
}

impl InputFiles {
    /// One input file, e.g. `InputFiles::file(p, "the input")`.
    pub fn file(path: &Path, what: impl Into<String>) -> InputFiles {
        let mut f = InputFiles::default();
        f.add_file(path, what);
        f
    }
    /// Adds a file the input reads (header, data file, slice, frame file).
    pub fn add_file(&mut self, path: &Path, what: impl Into<String>) {
        self.files.push(Member { path: path.to_path_buf(), what: what.into() });
    }
    /// Adds a directory that is itself an input: neither it nor anything inside it may be written.
    pub fn add_dir(&mut self, path: &Path, what: impl Into<String>) {
        self.dirs.push(Member { path: path.to_path_buf(), what: what.into() });
    }
    /// Adds everything of `other`.
    pub fn extend(&mut self, other: InputFiles) {
        self.files.extend(other.files);
        self.dirs.extend(other.dirs);
    }
    /// The input files (not the directories), as reported.
    pub fn files(&self) -> impl Iterator<Item = &Path> {
        self.files.iter().map(|m| m.path.as_path())
    }
    /// The input directories, as reported.
    pub fn dirs(&self) -> impl Iterator<Item = &Path> {
        self.dirs.iter().map(|m| m.path.as_path())
    }

    /// Resolved identities; inputs that do not exist (an in-memory volume's label) are skipped.
    fn resolved(&self) -> (Vec<(FileId, &Member)>, Vec<(FileId, &Member)>) {
        (resolve(&self.files), resolve(&self.dirs))
    }
}

fn resolve(v: &[Member]) -> Vec<(FileId, &Member)> {
    v.iter().filter_map(|m| file_id(&m.path).map(|id| (id, m))).collect()
}

fn refuse(output: &Path, flag: &str, input: &Path, what: String) -> Error {
    Error::OutputIsInput {
        output: output.to_path_buf(),
        input: input.to_path_buf(),
        what: format!("{flag} {}: {what}; refusing to overwrite an input (choose another output)", output.display()),
    }
}

/// The directory an output named `path` is created in (`.` for a bare name).
fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Refuses when `dir` (resolved) is an input directory or lies inside one.
fn check_not_inside(dir: &Path, output: &Path, flag: &str, dirs: &[(FileId, &Member)]) -> Result<()> {
    if dirs.is_empty() {
        return Ok(());
    }
    // Canonical, so `..` and symlinked components are resolved before walking up; a directory
    // not created yet is judged by its nearest existing ancestor.
    let Some(canon) = dir
        .ancestors()
        .map(|a| if a.as_os_str().is_empty() { Path::new(".") } else { a })
        .find_map(|a| std::fs::canonicalize(a).ok())
    else {
        return Ok(());
    };
    for a in canon.ancestors() {
        let Some(id) = file_id(a) else { continue };
        if let Some((_, m)) = dirs.iter().find(|(d, _)| *d == id) {
            return Err(refuse(
                output,
                flag,
                &m.path,
                format!("would be written inside {} {}", m.what, m.path.display()),
            ));
        }
    }
    Ok(())
}

/// Checks an output **file** before any work: it must not be an existing directory, must not be
/// (by identity) any input file or input directory, and must not be created inside an input
/// directory. `flag` names the option in the message (`-o`, `--contact-sheet`, ...).
pub fn check_output(output: &Path, flag: &str, inputs: &InputFiles) -> Result<()> {
    let (files, dirs) = inputs.resolved();
    if let Some(id) = file_id(output) {
        if let Some((_, m)) = files.iter().find(|(f, _)| *f == id) {
            return Err(refuse(output, flag, &m.path, format!("is the same file as {} {}", m.what, m.path.display())));
        }
        if let Some((_, m)) = dirs.iter().find(|(d, _)| *d == id) {
            return Err(refuse(output, flag, &m.path, format!("is {} {}", m.what, m.path.display())));
        }
    }
    check_not_inside(&parent_dir(output), output, flag, &dirs)?;
    if output.is_dir() {
        // As `util::AtomicFile::create` says it (exit 3), but before any work.
        return Err(Error::invalid(output, format!("output path is a directory ({flag} expects a file name)")));
    }
    Ok(())
}

/// Checks a directory in which only fresh, uniquely named temporary files are created (a scratch
/// directory): such files never replace anything, so only a directory inside an input is refused.
pub fn check_scratch_dir(dir: &Path, flag: &str, inputs: &InputFiles) -> Result<()> {
    let (_, dirs) = inputs.resolved();
    check_not_inside(dir, dir, flag, &dirs)
}

/// Checks an output **directory** in which files of fixed names are written (fv-bench): it must not
/// be an input file, must not be or lie inside an input directory, and must not directly hold an
/// input file (whose name the writes could take).
pub fn check_output_dir(dir: &Path, flag: &str, inputs: &InputFiles) -> Result<()> {
    let (files, dirs) = inputs.resolved();
    if let Some(id) = file_id(dir) {
        if let Some((_, m)) = files.iter().find(|(f, _)| *f == id) {
            return Err(refuse(dir, flag, &m.path, format!("is the same file as {} {}", m.what, m.path.display())));
        }
        if !dir.is_dir() {
            return Err(Error::usage(format!("{flag} {}: exists and is not a directory", dir.display())));
        }
        for (_, m) in &files {
            if file_id(&parent_dir(&m.path)) == Some(id) {
                return Err(refuse(dir, flag, &m.path, format!("holds {} {}", m.what, m.path.display())));
            }
        }
        check_not_inside(dir, dir, flag, &dirs)
    } else {
        // Not created yet: it will be created in its parent.
        check_not_inside(&parent_dir(dir), dir, flag, &dirs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_file_by_any_spelling_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a.nrrd");
        std::fs::write(&a, b"x").unwrap();
        let inputs = InputFiles::file(&a, "the input");
        let link = d.path().join("l.nrrd");
        std::os::unix::fs::symlink(&a, &link).unwrap();
        let hard = d.path().join("h.nrrd");
        std::fs::hard_link(&a, &hard).unwrap();
        let dotted = d.path().join(".").join("a.nrrd");
        for o in [&a, &link, &hard, &dotted] {
            let e = check_output(o, "-o", &inputs).unwrap_err();
            assert!(matches!(e, Error::OutputIsInput { .. }), "{o:?}: {e}");
            assert_eq!(e.exit_code(), 2);
        }
        assert!(check_output(&d.path().join("b.fvs"), "-o", &inputs).is_ok());
        let e = check_output(d.path(), "-o", &inputs).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
    }

    #[test]
    fn nothing_inside_an_input_directory() {
        let d = tempfile::tempdir().unwrap();
        let z = d.path().join("img.zarr");
        std::fs::create_dir_all(z.join("0")).unwrap();
        let mut inputs = InputFiles::default();
        inputs.add_dir(&z, "the OME-Zarr store");
        for o in [z.clone(), z.join("0"), z.join("0/new.fvs"), z.join("new.fvs"), z.join("0/../x")] {
            let e = check_output(&o, "-o", &inputs).unwrap_err();
            assert!(matches!(e, Error::OutputIsInput { .. }), "{o:?}: {e}");
        }
        assert!(check_output(&d.path().join("img.fvs"), "-o", &inputs).is_ok());
        assert!(check_scratch_dir(&z.join("0"), "--scratch", &inputs).is_err());
        assert!(check_scratch_dir(d.path(), "--scratch", &inputs).is_ok());
        assert!(check_output_dir(&z.join("bench"), "-o", &inputs).is_err());
    }

    #[test]
    fn output_dir_must_not_hold_inputs() {
        let d = tempfile::tempdir().unwrap();
        let bin = d.path().join("fv-prep");
        std::fs::write(&bin, b"x").unwrap();
        let inputs = InputFiles::file(&bin, "the fv-prep binary it runs");
        assert!(check_output_dir(d.path(), "-o", &inputs).is_err());
        assert!(check_output_dir(&bin, "-o", &inputs).is_err());
        assert!(check_output_dir(&d.path().join("out"), "-o", &inputs).is_ok());
    }
}
