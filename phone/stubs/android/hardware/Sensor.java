// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware;
public final class Sensor {
    public static final int TYPE_ACCELEROMETER = 1;
    public static final int TYPE_LIGHT = 5;
    public static final int TYPE_GYROSCOPE = 4;
    public int getType() { throw new RuntimeException("Stub!"); }
}
