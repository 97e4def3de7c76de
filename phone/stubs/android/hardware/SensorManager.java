// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware;
public abstract class SensorManager {
    public static final int SENSOR_DELAY_GAME = 1;
    public Sensor getDefaultSensor(int type) { throw new RuntimeException("Stub!"); }
    public boolean registerListener(SensorEventListener l, Sensor s, int delay, android.os.Handler h) { throw new RuntimeException("Stub!"); }
}
