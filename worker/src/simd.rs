//! Run-time SIMD dispatch for plain loops (the MLP's element-wise kernels, the ray scans).

/// Runs `kernel(args)` under pulp's run-time SIMD dispatch, so that the plain loops inside it
/// are auto-vectorised for the widest instruction set the CPU has (AVX2+FMA or AVX-512)
/// instead of the x86-64 baseline (SSE2) the crate is compiled for. Results are unchanged:
/// LLVM does not reassociate or contract floating-point operations without fast-math.
///
/// `kernel` must be an `#[inline(always)]` fn item (not a closure: LLVM would not inline a
/// closure's body into the dispatched function, leaving it at SSE2).
#[inline(always)]
pub(crate) fn dispatch<A, R, F: FnOnce(A) -> R>(kernel: F, args: A) -> R {
    struct Op<F, A>(F, A);
    impl<A, R, F: FnOnce(A) -> R> pulp::WithSimd for Op<F, A> {
        type Output = R;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> R {
            (self.0)(self.1)
        }
    }
    pulp::Arch::new().dispatch(Op(kernel, args))
}
