//! Run-time SIMD dispatch for plain loops (the MLP's element-wise kernels, the ray scans).

use std::marker::PhantomData;

/// Plain loops over `A` that [`dispatch`] compiles for the machine's widest vectors.
pub(crate) trait Kernel<A> {
    /// What the loops return.
    type Output;

    /// The loops. Every implementation must be `#[inline(always)]`: the body gets the wide
    /// instructions only where it is inlined into `dispatch`'s target-feature functions.
    fn run(args: A) -> Self::Output;
}

/// Runs `K::run(args)` under pulp's run-time SIMD dispatch, so that the plain loops inside it
/// are auto-vectorised for the widest instruction set the CPU has (AVX2+FMA or AVX-512)
/// instead of the x86-64 baseline (SSE2) the crate is compiled for. Results are unchanged:
/// LLVM does not reassociate or contract floating-point operations without fast-math.
///
/// A kernel is a type with an associated function rather than a fn item: a fn item is called
/// through its `FnOnce::call_once` shim, which LLVM did not inline into the target-feature
/// functions for the larger or shared kernels, so the ray scan and the gradient norm's sum of
/// squares ran at SSE2 until stop 43 (`objdump -d`: pulp's `V4::vectorize` was a `jmp` to it).
#[inline(always)]
pub(crate) fn dispatch<A, K: Kernel<A>>(_kernel: K, args: A) -> K::Output {
    struct Op<K, A>(PhantomData<K>, A);
    impl<A, K: Kernel<A>> pulp::WithSimd for Op<K, A> {
        type Output = K::Output;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> K::Output {
            K::run(self.1)
        }
    }
    pulp::Arch::new().dispatch(Op(PhantomData::<K>, args))
}
