//! One AFL++ harness for every target of `cannula-fuzz`: `cannula-afl TARGET`
//! reads inputs from AFL++ and runs the target's parser on each; a panic is
//! a crash. Built and run by `scripts/afl.sh`.

fn main() {
    let name = std::env::args().nth(1).unwrap_or_default();
    if name == "--list" {
        for t in cannula_fuzz::TARGETS {
            if !cannula_fuzz::NEEDS_ANALYZER.contains(&t.name) {
                println!("{}", t.name);
            }
        }
        return;
    }
    let Some(target) = cannula_fuzz::target(&name).filter(|t| !cannula_fuzz::NEEDS_ANALYZER.contains(&t.name)) else {
        let names: Vec<&str> = cannula_fuzz::TARGETS.iter().map(|t| t.name).collect();
        eprintln!("usage: cannula-afl TARGET (one of: {})", names.join(", "));
        std::process::exit(2);
    };
    afl::fuzz!(|data: &[u8]| {
        let _ = (target.run)(data);
    });
}
