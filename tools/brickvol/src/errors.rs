//! How an error reaches the user: one line, each part of the chain once, with what to do.
//!
//! Library errors carry their cause both in their message (`"{path}: {source}"`) and as their
//! `source()`, and the CLI adds context that often names the same path, so printing the chain
//! as it is says things twice (`cannot read x: x: No such file or directory (os error 2): No
//! such file or directory (os error 2)`). [`render`] drops a part that an outer part already
//! contains and a path that the part before it ends with, and appends a hint for the common OS
//! errors.

use std::io::ErrorKind;

/// The whole chain of `e` as one line (without the `error: ` prefix).
pub fn render(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if text.is_empty() || parts.iter().any(|p| p.contains(&text)) {
            continue;
        }
        parts.push(text);
    }
    let mut line = String::new();
    for part in parts {
        let mut part = part.as_str();
        // "cannot open P" followed by "P: reason": say P once.
        if let Some((head, rest)) = part.split_once(": ")
            && !head.is_empty()
            && line.ends_with(head)
        {
            part = rest;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(part);
    }
    if let Some(hint) = hint(e)
        && !line.contains(hint)
    {
        line.push_str("; ");
        line.push_str(hint);
    }
    line
}

/// What to do, in the CLI's terms, about an error the libraries report in theirs.
fn library_hint(e: &anyhow::Error) -> Option<&'static str> {
    use brickvol_store::StoreError;
    use brickvol_volume::VolumeError;
    for c in e.chain() {
        let volume = c
            .downcast_ref::<VolumeError>()
            .or_else(|| match c.downcast_ref() {
                Some(StoreError::Volume(v)) => Some(v.as_ref()),
                _ => None,
            });
        if let Some(VolumeError::UnknownFormat { .. }) = volume {
            return Some(
                "for a raw file give --dims X,Y,Z --type u8|u16|i16|f32 [--endian little|big]",
            );
        }
        if let Some(StoreError::BadBrick { .. }) = c.downcast_ref::<StoreError>() {
            return Some("run `brickvol verify STORE` to list every damaged brick");
        }
    }
    None
}

/// What to do about the innermost OS error of the chain, when there is a general answer.
fn hint(e: &anyhow::Error) -> Option<&'static str> {
    if let Some(h) = library_hint(e) {
        return Some(h);
    }
    // The store shares its I/O errors behind an Arc, so the cause may be either.
    let io = e
        .chain()
        .filter_map(|c| {
            c.downcast_ref::<std::io::Error>().or_else(|| {
                c.downcast_ref::<std::sync::Arc<std::io::Error>>()
                    .map(|a| a.as_ref())
            })
        })
        .last()?;
    Some(match io.kind() {
        ErrorKind::NotFound => "check the path",
        ErrorKind::PermissionDenied => "check the permissions, or use another path",
        ErrorKind::StorageFull | ErrorKind::QuotaExceeded => "free some space or write elsewhere",
        ErrorKind::ReadOnlyFilesystem => "write elsewhere",
        ErrorKind::NotADirectory => "a part of the path is a file, not a directory",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Io {
        path: String,
        source: std::io::Error,
    }
    impl std::fmt::Display for Io {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "{}: {}", self.path, self.source)
        }
    }
    impl std::error::Error for Io {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.source)
        }
    }

    #[test]
    fn each_part_once_with_a_hint() {
        let io = std::io::Error::from(ErrorKind::NotFound);
        let e = anyhow::Error::new(Io {
            path: "x.nrrd".into(),
            source: io,
        })
        .context("cannot read x.nrrd");
        let line = render(&e);
        assert_eq!(line.matches("x.nrrd").count(), 1, "{line}");
        assert_eq!(line.matches("entity not found").count(), 1, "{line}");
        assert!(line.starts_with("cannot read x.nrrd: "), "{line}");
        assert!(line.ends_with("; check the path"), "{line}");
        // Different paths are both kept.
        let e = anyhow::Error::new(Io {
            path: "s.bvol/manifest.json".into(),
            source: std::io::Error::other("bad"),
        })
        .context("cannot open s.bvol");
        assert_eq!(render(&e), "cannot open s.bvol: s.bvol/manifest.json: bad");
        assert_eq!(render(&anyhow::anyhow!("plain")), "plain");
    }
}
