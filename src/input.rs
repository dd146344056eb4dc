//! Reading the files a user names, with a size cap: a config, a state file or a weight file
//! that is endless (`/dev/zero`, a link to it) or huge is refused with an error naming the file
//! before it can exhaust memory.

use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// The largest config or run-state text read (`config.toml`, `state.json`, `--config`).
pub const MAX_TEXT_BYTES: u64 = 16 << 20;

/// The largest state file read (`eval --states`).
pub const MAX_STATES_BYTES: u64 = 256 << 20;

/// The largest weight or checkpoint file read (`.bpk`, `.safetensors`, `.pth`).
pub const MAX_WEIGHT_BYTES: u64 = 512 << 20;

fn too_large(path: &Path, what: &str, cap: u64) -> Error {
    Error::Invalid(format!(
        "{}: larger than the {} MiB read for {what}; is it the right file?",
        path.display(),
        cap >> 20
    ))
}

/// The bytes of the file at `path` (`what` it is, for the error), at most `cap` of them: a
/// longer file, or an endless stream, is an error naming it.
pub fn read_capped(path: &Path, what: &str, cap: u64) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    if len > cap {
        return Err(too_large(path, what, cap));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > cap {
        return Err(too_large(path, what, cap));
    }
    Ok(bytes)
}

/// [`read_capped`] as UTF-8 text.
pub fn read_text_capped(path: &Path, what: &str, cap: u64) -> Result<String> {
    String::from_utf8(read_capped(path, what, cap)?).map_err(|e| {
        Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()),
        )
    })
}

/// Checks that `path` is a regular file (after links) of at most `cap` bytes, for readers that
/// open it themselves (the zip of a `.pth`).
pub fn check_regular_file(path: &Path, what: &str, cap: u64) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::Invalid(format!(
            "{}: not a regular file, so not read as {what}",
            path.display()
        )));
    }
    if meta.len() > cap {
        return Err(too_large(path, what, cap));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_endless_stream_is_cut_at_the_cap_with_its_name() {
        let err = read_capped(Path::new("/dev/zero"), "a config", 1 << 10).unwrap_err();
        let message = err.to_string();
        assert!(
            message.contains("/dev/zero") && message.contains("a config"),
            "{message}"
        );
        assert!(check_regular_file(Path::new("/dev/zero"), "weights", 1 << 10).is_err());
    }

    #[test]
    fn a_file_at_the_cap_is_read_whole() {
        let path = std::env::temp_dir().join(format!("neural-oc-input-{}", std::process::id()));
        std::fs::write(&path, vec![7u8; 1024]).unwrap();
        assert_eq!(read_capped(&path, "x", 1024).unwrap().len(), 1024);
        assert!(read_capped(&path, "x", 1023).is_err());
        std::fs::remove_file(&path).unwrap();
    }
}
