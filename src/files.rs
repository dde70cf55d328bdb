//! Reading files, the one way the library does it: only regular files (a FIFO would
//! block, a device such as `/dev/zero` never ends), never more than a stated number of
//! bytes (checked against the size before the read and enforced during it, in case the
//! file grows), and into a buffer of lensfit's own, so that a file changed or truncated
//! meanwhile gives different bytes, never a fault.
//!
//! Contact points: [`crate::mesh::load_path_with`] (mesh files and glTF side-car
//! buffers) and the scene's [`crate::render::scene::DirResolver`].

use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// The largest file the library reads unless told otherwise: 1 GiB.
pub const DEFAULT_MAX_BYTES: u64 = 1 << 30;

/// The bytes of the regular file at `path` (symbolic links followed), at most
/// `max_bytes` of them.
///
/// Errors: [`Error::Io`] when the file cannot be read, [`Error::NotAFile`] when `path`
/// names a folder, a FIFO, a socket or a device, [`Error::TooLarge`] for a file over
/// `max_bytes`.
///
/// ```
/// use lensfit::files::read_regular;
/// let err = read_regular(std::path::Path::new("/dev/zero"), 1 << 20).unwrap_err();
/// assert!(matches!(err, lensfit::Error::NotAFile { .. }), "{err}");
/// ```
pub fn read_regular(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let (file, size) = open_regular(path)?;
    if size > max_bytes {
        return Err(too_large(size, max_bytes));
    }
    let bytes = read_at_most(file, path, max_bytes.saturating_add(1))?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64, max_bytes));
    }
    Ok(bytes)
}

/// The first `len` bytes of the regular file at `path` (for a glTF buffer of declared
/// `byteLength`): the rest of the file is not read.
///
/// Errors: those of [`read_regular`], and [`Error::Parse`] when the file is shorter.
pub fn read_prefix(path: &Path, len: u64, format: &'static str) -> Result<Vec<u8>> {
    let (file, _) = open_regular(path)?;
    let bytes = read_at_most(file, path, len)?;
    if (bytes.len() as u64) < len {
        return Err(Error::Parse {
            format,
            message: format!(
                "{} holds {} bytes, fewer than the {len} declared",
                path.display(),
                bytes.len()
            ),
        });
    }
    Ok(bytes)
}

fn too_large(got: u64, limit: u64) -> Error {
    Error::TooLarge {
        what: "file bytes",
        got,
        limit,
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Opens `path` after checking that it names a regular file (so that opening cannot
/// block on a FIFO), and checks the opened file again (the name may have changed).
fn open_regular(path: &Path) -> Result<(std::fs::File, u64)> {
    let not_a_file = |meta: &std::fs::Metadata| Error::NotAFile {
        path: path.to_path_buf(),
        kind: kind_of(meta),
    };
    let meta = std::fs::metadata(path).map_err(io(path))?;
    if !meta.is_file() {
        return Err(not_a_file(&meta));
    }
    let file = std::fs::File::open(path).map_err(io(path))?;
    let meta = file.metadata().map_err(io(path))?;
    if !meta.is_file() {
        return Err(not_a_file(&meta));
    }
    Ok((file, meta.len()))
}

fn read_at_most(file: std::fs::File, path: &Path, limit: u64) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    file.take(limit).read_to_end(&mut bytes).map_err(io(path))?;
    Ok(bytes)
}

/// What a non-regular file is, for the error message.
fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    if t.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
    }
    "a special file"
}
