//! The hardware-in-the-loop fault matrix's process-level rows, run as CI
//! runs them: the release binary against the simulated SDH firmware on a
//! pseudo-terminal, judged from the hand's side (`handover hil`). The table
//! is printed and written to target/hil-matrix.txt.

mod common;

#[test]
fn every_row_of_the_fault_matrix_passes() {
    let out = common::handover(&["hil", "--normal-s", "12", "--fault-s", "6"]);
    let stdout = common::text(&out.stdout);
    println!("{stdout}");
    let _ = std::fs::write(common::root().join("target/hil-matrix.txt"), &stdout);
    assert!(out.status.success(), "{stdout}\n{}", common::text(&out.stderr));
    assert!(stdout.contains("fault matrix: 7/7 rows pass"), "{stdout}");
    assert!(!stdout.contains("[FAIL]"), "{stdout}");
}
