// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.content;
public class ContextWrapper extends Context {
    public ContextWrapper(Context base) { throw new RuntimeException("Stub!"); }
    public Object getSystemService(String name) { throw new RuntimeException("Stub!"); }
    public String getPackageName() { throw new RuntimeException("Stub!"); }
    public String getOpPackageName() { throw new RuntimeException("Stub!"); }
    public Context getApplicationContext() { throw new RuntimeException("Stub!"); }
}
