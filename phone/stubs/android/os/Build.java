// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.os;
public class Build {
    public static final String MODEL = null;
    public static class VERSION {
        public static final String RELEASE = null;
    }
}
