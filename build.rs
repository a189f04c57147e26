//! Link flags of the `cannula` binary only (the libraries and dependencies
//! are built as before, so this costs no rebuild of them).

fn main() {
    // Relative relocations packed (DT_RELR): the loader applies 80 k of them at
    // every start, which was 7 % of a short `errors`. Needs GNU ld ≥ 2.38 and
    // glibc ≥ 2.36 on Linux; elsewhere the flag is left out.
    let linux_gnu = std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux")
        && std::env::var("CARGO_CFG_TARGET_ENV").as_deref() == Ok("gnu");
    if linux_gnu {
        println!("cargo:rustc-link-arg-bins=-Wl,-z,pack-relative-relocs");
        // Our crates' line tables (and std's), zlib-compressed in the file:
        // std's backtrace reads compressed sections, so a panic still names
        // file and line (checked by hand: `at ./file.rs:LINE:COL`).
        println!("cargo:rustc-link-arg-bins=-Wl,--compress-debug-sections=zlib");
        // Not position-independent: the linker then resolves what the loader
        // relocated at every start (and copied on write, page by page):
        // `cannula --version` 2.4 → 1.5 ms, 575 → 149 page faults, and a
        // millisecond off every command. The cost is that the executable's
        // own image is not address-randomized (its libraries still are);
        // CANNULA_PIE=1 at build time keeps a PIE, for packagers that require it.
        if std::env::var_os("CANNULA_PIE").is_none_or(|v| v.is_empty() || v == "0") {
            println!("cargo:rustc-link-arg-bins=-no-pie");
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=CANNULA_PIE");
}
