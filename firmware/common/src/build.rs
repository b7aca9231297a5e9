//! The firmware images' build-script logic, run on the build machine by each
//! image's thin `build.rs` (this crate as a build-dependency with feature `build`).
//!
//! For a bare-metal target (and, for an image behind a feature, with that feature
//! on) it copies the package's `memory.x` into `OUT_DIR`, puts `OUT_DIR` on the
//! linker's search path and links the binaries with cortex-m-rt's `-Tlink.x`
//! (which includes `memory.x`), optionally writing a linker map. For the host it
//! does nothing, so host `cargo build`/`cargo test` of the logic libraries never
//! sees a linker script. It owns no memory layout: each package's `memory.x` does.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One image's link set-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Image<'a> {
    /// The binary's name (names the linker map, `NAME.map` in `OUT_DIR`).
    pub name: &'a str,
    /// Only link for the chip when this cargo feature is on (`Some("chip")`), or
    /// whenever the target is bare metal (`None`).
    pub feature: Option<&'a str>,
    /// Whether to write a linker map next to the build output.
    pub map: bool,
}

/// What the build script must do, worked out from the environment cargo gives it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Plan {
    /// Copy `memory.x` to this file (`OUT_DIR/memory.x`); `None` for the host.
    pub copy_memory_x_to: Option<PathBuf>,
    /// The `cargo:` lines to print, in order.
    pub directives: String,
}

/// Why the build script failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// Cargo did not set `OUT_DIR` (not run as a build script).
    #[error("OUT_DIR is not set: run this from a build.rs under cargo")]
    NoOutDir,
    /// `memory.x` could not be copied into `OUT_DIR`.
    #[error("copying memory.x into OUT_DIR: {0} (is memory.x next to Cargo.toml?)")]
    CopyMemoryX(std::io::Error),
}

/// Works out what to do for `image` from cargo's environment (`var` returns a
/// variable's value): `CARGO_CFG_TARGET_OS`, `CARGO_FEATURE_<FEATURE>`, `OUT_DIR`.
pub fn plan(image: &Image<'_>, var: impl Fn(&str) -> Option<String>) -> Result<Plan, BuildError> {
    let mut directives =
        String::from("cargo:rerun-if-changed=memory.x\ncargo:rerun-if-changed=build.rs\n");
    let bare_metal = var("CARGO_CFG_TARGET_OS").as_deref() == Some("none");
    let feature_on = image.feature.is_none_or(|f| {
        var(&format!(
            "CARGO_FEATURE_{}",
            f.to_uppercase().replace('-', "_")
        ))
        .is_some()
    });
    if !(bare_metal && feature_on) {
        return Ok(Plan {
            copy_memory_x_to: None,
            directives,
        });
    }
    let out = PathBuf::from(var("OUT_DIR").ok_or(BuildError::NoOutDir)?);
    let _ = writeln!(directives, "cargo:rustc-link-search={}", out.display());
    // Only the binaries link; a library in the same package is plain Rust.
    directives.push_str("cargo:rustc-link-arg-bins=-Tlink.x\n");
    if image.map {
        let _ = writeln!(
            directives,
            "cargo:rustc-link-arg-bins=-Map={}",
            out.join(format!("{}.map", image.name)).display()
        );
    }
    Ok(Plan {
        copy_memory_x_to: Some(out.join("memory.x")),
        directives,
    })
}

/// The whole build script for `image`: plans from the process environment, copies
/// `memory.x` (from the package directory, where cargo runs build scripts) and
/// prints the directives.
pub fn link_image(image: &Image<'_>) -> Result<(), BuildError> {
    let plan = plan(image, |k| std::env::var(k).ok())?;
    if let Some(to) = &plan.copy_memory_x_to {
        std::fs::copy(Path::new("memory.x"), to).map_err(BuildError::CopyMemoryX)?;
    }
    print!("{}", plan.directives);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    const ONBOARD: Image<'static> = Image {
        name: "brittlestar-onboard",
        feature: Some("chip"),
        map: true,
    };

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn the_host_gets_no_linker_script() {
        let p = plan(
            &ONBOARD,
            env(&[
                ("CARGO_CFG_TARGET_OS", "linux"),
                ("CARGO_FEATURE_CHIP", "1"),
                ("OUT_DIR", "/o"),
            ]),
        )
        .expect("plan");
        assert_eq!(p.copy_memory_x_to, None);
        assert!(!p.directives.contains("link.x"), "{}", p.directives);
        assert!(p.directives.contains("rerun-if-changed=memory.x"));
    }

    #[test]
    fn the_chip_without_its_feature_gets_no_linker_script() {
        let p = plan(
            &ONBOARD,
            env(&[("CARGO_CFG_TARGET_OS", "none"), ("OUT_DIR", "/o")]),
        )
        .expect("plan");
        assert_eq!(p.copy_memory_x_to, None);
    }

    #[test]
    fn the_chip_links_with_link_x_memory_x_and_a_map() {
        let p = plan(
            &ONBOARD,
            env(&[
                ("CARGO_CFG_TARGET_OS", "none"),
                ("CARGO_FEATURE_CHIP", "1"),
                ("OUT_DIR", "/o"),
            ]),
        )
        .expect("plan");
        assert_eq!(p.copy_memory_x_to, Some(PathBuf::from("/o/memory.x")));
        assert!(
            p.directives.contains("cargo:rustc-link-search=/o\n"),
            "{}",
            p.directives
        );
        assert!(p
            .directives
            .contains("cargo:rustc-link-arg-bins=-Tlink.x\n"));
        assert!(p.directives.contains("-Map=/o/brittlestar-onboard.map"));
        let qemu = Image {
            name: "q",
            feature: None,
            map: false,
        };
        let p = plan(
            &qemu,
            env(&[("CARGO_CFG_TARGET_OS", "none"), ("OUT_DIR", "/o")]),
        )
        .expect("plan");
        assert!(p.directives.contains("-Tlink.x") && !p.directives.contains("-Map"));
    }

    #[test]
    fn a_missing_out_dir_is_a_clear_error() {
        let e = plan(
            &ONBOARD,
            env(&[("CARGO_CFG_TARGET_OS", "none"), ("CARGO_FEATURE_CHIP", "1")]),
        )
        .expect_err("no OUT_DIR");
        assert!(e.to_string().contains("OUT_DIR"), "{e}");
    }
}
