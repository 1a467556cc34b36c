//! Property-based fuzzing of the two inputs a user or a peer controls: the
//! scenario file and the messages. Neither may panic, and a corrupt message
//! never reaches the actuators.

use proptest::prelude::*;
use selftrig_runtime::messages::{Command, MAX_HORIZON};
use selftrig_runtime::nodes::{ControllerNode, PlantNode, SamplerNode};
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{embedded_text, Scenario};

fn base() -> &'static str {
    embedded_text("paper-helix").unwrap()
}

fn mutate(text: &str, line: usize, op: u8, junk: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let i = line % lines.len();
    match op % 5 {
        0 => {
            lines.remove(i);
        }
        1 => lines[i] = junk.to_string(),
        2 => lines.insert(i, junk.to_string()),
        3 => {
            // Replace the value of a `key = value` line.
            if let Some((k, _)) = lines[i].clone().split_once('=') {
                lines[i] = format!("{k}= {junk}");
            }
        }
        _ => {
            let cut = lines[i].len() / 2;
            lines[i].truncate(cut);
        }
    }
    lines.join("\n")
}

fn floaty() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        -1e3..1e3f64,
        any::<f64>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn scenario_parser_never_panics_and_errors_are_one_line(
        line in 0usize..200, op in any::<u8>(),
        junk in prop_oneof![
            Just("-1".to_string()), Just("nan".to_string()), Just("1e999".to_string()),
            Just("\"text\"".to_string()), Just("[1, 2]".to_string()), Just("{ a = 1 }".to_string()),
            Just("[table".to_string()), Just("0".to_string()), "[a-z_ =\\[\\]{}\",.0-9-]{0,24}",
        ],
    ) {
        let text = mutate(base(), line, op, &junk);
        match Scenario::parse(&text, "fuzz.toml") {
            // Accepted: the nodes build from it (no configuration error left
            // for run time), and it survives the trip to a node process
            // (the launcher sends it as TOML; the node parses it again).
            Ok(s) => {
                let spec = PolicySpec::resolve(&s, &PolicyOverrides::default());
                prop_assert!(spec.is_ok(), "{:?}", spec.err());
                let ctrl = ControllerNode::new(&s, &spec.unwrap(), 1);
                prop_assert!(ctrl.is_ok(), "accepted but the controller refuses it: {:?}", ctrl.err());
                let again = Scenario::parse(&toml::to_string(&s).unwrap(), "node.toml");
                prop_assert!(again.is_ok(), "accepted, refused by a node: {:?}", again.err());
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.starts_with("fuzz.toml:"), "{}", msg);
                prop_assert_eq!(msg.lines().count(), 1, "{}", msg);
            }
        }
    }

    #[test]
    fn corrupt_commands_never_reach_the_actuators(
        epoch in 0u32..3, seq in 0u64..5, first in 0u64..4, ticks in 0u32..(MAX_HORIZON as u32 + 3),
        value in floaty(), at in 0usize..(MAX_HORIZON * 6),
    ) {
        let mut sc = Scenario::load("paper-helix").unwrap();
        sc.duration_s = 0.02;
        let mut plant = PlantNode::new(&sc, sc.ticks());
        let mut c = Command { epoch, seq, first_tick: first, ticks, ..Command::default() };
        for f in c.forces.iter_mut() { *f = [1.0; 6]; }
        c.forces[at / 6][at % 6] = value;
        let accepted = plant.receive_command_now(&c).outcome.is_ok();
        let valid = ticks >= 1 && ticks as usize <= MAX_HORIZON
            && c.forces[..ticks as usize].iter().flatten().all(|f| f.is_finite());
        prop_assert!(!accepted || valid, "accepted an invalid command");
        for _ in 0..4 {
            prop_assert!(plant.current_force().iter().all(|f| f.is_finite()));
            plant.step();
        }
    }

    #[test]
    fn corrupt_samples_are_refused(field in 0usize..26, value in floaty(), seq_back in 0u64..3) {
        let sc = Scenario::load("paper-helix").unwrap();
        let spec = PolicySpec::resolve(&sc, &PolicyOverrides::default()).unwrap();
        let plant = PlantNode::new(&sc, sc.ticks());
        let mut sampler = SamplerNode::new();
        let mut ctrl = ControllerNode::new(&sc, &spec, 16).unwrap();
        let mut cmd = Command::default();
        let good = sampler.read(&plant.registers(), 0, 0);
        prop_assert!(ctrl.on_sample(&good, 0, None, &mut cmd).is_ok());
        let mut s = sampler.read(&plant.registers(), 0, 0);
        s.seq -= seq_back;
        match field {
            0 => s.t = value,
            1..=13 => s.state[field - 1] = value,
            14..=19 => s.y_ddot[field - 14] = value,
            _ => s.applied[field - 20] = value,
        }
        let r = ctrl.on_sample(&s, 0, None, &mut cmd);
        if seq_back > 0 {
            prop_assert!(r.is_err(), "duplicate accepted");
        } else if !value.is_finite() {
            prop_assert!(r.is_err(), "non-finite sample accepted");
        }
        if r.is_ok() {
            prop_assert!(cmd.is_valid());
        }
        // A refused sample (but a duplicate) is answered by a command that
        // carries only the next read.
        if let Err(e) = &r {
            if e.answered() {
                prop_assert!(cmd.is_read_only());
                prop_assert_eq!(cmd.next_tick, s.tick + 1);
                prop_assert_eq!(cmd.sample_seq, s.seq);
            }
        }
    }
}
