// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.util;
public final class Range<T extends Comparable<? super T>> {
    public Range(T lower, T upper) { throw new RuntimeException("Stub!"); }
    public T getLower() { throw new RuntimeException("Stub!"); }
    public T getUpper() { throw new RuntimeException("Stub!"); }
}
