//! `import cannula` (issue 28): the Python module is built with maturin from
//! `python/`, installed into the interoperability venv and tested there with
//! pytest (`python/tests/`), against the CLI this test binary tests.

use std::path::PathBuf;
use std::process::Command;

use crate::util::{bin, python, repo, tempdir};

/// The target directory this test's cannula binary was built into: maturin
/// builds the module there too, so a warm run rebuilds nothing.
fn target_dir() -> PathBuf {
    let exe = PathBuf::from(bin());
    exe.parent()
        .and_then(|release| release.parent())
        .map_or_else(|| repo().join("target"), |t| t.to_owned())
}

#[test]
fn the_python_module_passes_its_tests() {
    let py = python();
    let venv_bin = py.parent().expect("the venv's bin").to_owned();
    let wheels = tempdir();
    let mut maturin = Command::new(venv_bin.join("maturin"));
    // Without what cargo sets for a test process (its CARGO_* and library
    // path): build scripts that watch them would rebuild the module's crates on every
    // switch between this test and a build from a shell.
    for (key, _) in std::env::vars_os() {
        let key = key.to_string_lossy().into_owned();
        if (key.starts_with("CARGO_") && key != "CARGO_HOME" && key != "CARGO_TARGET_DIR")
            || key == "CARGO"
            || key == "LD_LIBRARY_PATH"
        {
            maturin.env_remove(&key);
        }
    }
    let o = maturin
        .args(["build", "--release", "--quiet", "--manifest-path"])
        .arg(repo().join("python/Cargo.toml"))
        .arg("--out")
        .arg(wheels.path())
        .env("CARGO_TARGET_DIR", target_dir())
        .output()
        .expect("maturin runs");
    assert!(
        o.status.success(),
        "maturin build failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let wheel = std::fs::read_dir(wheels.path())
        .expect("the wheel directory")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "whl"))
        .expect("a wheel");
    // The wheel stays small (the 40 MB).
    let size = std::fs::metadata(&wheel).expect("the wheel").len();
    assert!(size <= 40 << 20, "{} is {size} bytes", wheel.display());
    let o = Command::new(&py)
        .args(["-m", "pip", "install", "-q", "--no-deps", "--force-reinstall"])
        .arg(&wheel)
        .output()
        .expect("pip runs");
    assert!(
        o.status.success(),
        "pip install failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new(&py)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(repo().join("python/tests"))
        .env("CANNULA_BIN", bin())
        .output()
        .expect("pytest runs");
    assert!(
        o.status.success(),
        "pytest failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}
