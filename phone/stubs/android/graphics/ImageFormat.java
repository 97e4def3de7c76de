// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.graphics;
public class ImageFormat {
    public static final int YUV_420_888 = 35;
}
