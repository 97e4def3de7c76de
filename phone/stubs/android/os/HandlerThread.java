// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.os;
public class HandlerThread extends Thread {
    public HandlerThread(String name) { throw new RuntimeException("Stub!"); }
    public Looper getLooper() { throw new RuntimeException("Stub!"); }
}
