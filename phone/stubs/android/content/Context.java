// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.content;
public abstract class Context {
    public static final String SENSOR_SERVICE = "sensor";
    public abstract Object getSystemService(String name);
    public abstract String getPackageName();
    public String getOpPackageName() { throw new RuntimeException("Stub!"); }
    public abstract Context getApplicationContext();
}
