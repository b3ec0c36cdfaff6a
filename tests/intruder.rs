//! A local user who is not the owner, trying to enter a quadstep instance with iceoryx2 itself
//! (none of quadstep's own checks): `quadstep-intruder ROOT PREFIX INSTANCE`. Prints one line per
//! attempt, `<what>: refused (<why>)` or `<what>: OPEN`, and exits 0 only when every attempt was
//! refused. Run by `tests/security.rs` as a throwaway unprivileged user.

use iceoryx2::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [root, prefix, instance] = args.as_slice() else {
        eprintln!("usage: quadstep-intruder ROOT PREFIX INSTANCE");
        std::process::exit(2);
    };
    set_log_level(LogLevel::Fatal);
    let mut cfg = Config::default();
    cfg.global.set_root_path(&Path::new(root.as_bytes()).expect("root path"));
    cfg.global.prefix = FileName::new(prefix.as_bytes()).expect("prefix");
    let mut all_refused = true;
    let node = NodeBuilder::new()
        .name(&NodeName::new("intruder").expect("node name"))
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>();
    match node {
        Err(e) => println!("node: refused ({e:?})"),
        Ok(node) => {
            println!("node: OPEN");
            all_refused = false;
            let names = common::wire::ServiceNames::new(instance);
            for name in [&names.command, &names.sample] {
                let sn = ServiceName::new(name).expect("service name");
                match node.service_builder(&sn).event().open() {
                    Err(e) => println!("event {name}: refused ({e:?})"),
                    Ok(_) => println!("event {name}: OPEN"),
                }
            }
        }
    }
    std::process::exit(if all_refused { 0 } else { 1 });
}
