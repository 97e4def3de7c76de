// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware;
public class SensorEvent {
    public final float[] values = null;
    public Sensor sensor;
    public long timestamp;
}
