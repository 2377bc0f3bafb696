//! The instruction set the step code runs compiled for, picked once at run time.
//!
//! The binaries are built for the x86-64 baseline (SSE2), so that they start on any x86-64 CPU.
//! On one with AVX2 and FMA (x86-64-v3: Intel since Haswell, AMD since Excavator) [`Isa::run`]
//! runs the hot step code (the truth's RK4 sub-step, the observer's and the controller's model
//! evaluations) as a copy compiled for it: three-operand instructions, no register copies,
//! fewer spills. The arithmetic is the same operations in the same order (Rust never fuses a
//! multiply and an add into an FMA by itself), so both copies give the same bits; a test checks
//! it on the machine it runs on. `PANTO_ISA=baseline` in the environment keeps the baseline
//! copy, to compare or to measure it.
//!
//! The dispatch is [`pulp`]'s: its target-feature functions and their `unsafe` call stay in
//! that crate, this workspace forbids `unsafe`. Only code inlined into the closure gets the
//! wider instruction set, so what it calls in the hot path is `#[inline(always)]`.

/// Names the baseline in the `PANTO_ISA` environment variable.
pub const BASELINE: &str = "baseline";

/// The instruction set of this process's step code.
#[derive(Debug, Clone, Copy)]
pub struct Isa(pulp::Arch);

impl Isa {
    /// The best this CPU runs, or the baseline when `PANTO_ISA=baseline`.
    pub fn detect() -> Isa {
        if std::env::var("PANTO_ISA").is_ok_and(|v| v == BASELINE) {
            Isa::baseline()
        } else {
            Isa(pulp::Arch::new())
        }
    }

    /// The x86-64 baseline (or the target's plain build elsewhere).
    pub fn baseline() -> Isa {
        Isa(pulp::Arch::Scalar)
    }

    pub fn is_baseline(self) -> bool {
        matches!(self.0, pulp::Arch::Scalar)
    }

    /// `baseline`, or the instruction set detected (`x86-64-v3`).
    pub fn name(self) -> &'static str {
        if self.is_baseline() {
            BASELINE
        } else if cfg!(target_arch = "x86_64") {
            "x86-64-v3"
        } else {
            "simd"
        }
    }

    /// Runs `f` compiled for this instruction set; what `f` should run widened must be inlined
    /// into it. On the baseline `f` is called as it is.
    #[inline(always)]
    pub fn run<R>(self, f: impl FnOnce() -> R) -> R {
        match self.0 {
            pulp::Arch::Scalar => f(),
            arch => arch.dispatch(f),
        }
    }
}
