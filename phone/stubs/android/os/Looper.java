// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.os;
public final class Looper {
    public static void prepareMainLooper() { throw new RuntimeException("Stub!"); }
    public static void loop() { throw new RuntimeException("Stub!"); }
}
