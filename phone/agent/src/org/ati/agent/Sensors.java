package org.ati.agent;

import android.content.Context;
import android.hardware.Sensor;
import android.hardware.SensorEvent;
import android.hardware.SensorEventListener;
import android.hardware.SensorManager;
import android.os.Handler;
import android.os.HandlerThread;

import java.io.IOException;
import java.io.OutputStream;

/** The accelerometer, gyroscope and light sensor, forwarded as SensorSample messages. */
final class Sensors implements SensorEventListener {
    private volatile OutputStream sink;

    Sensors(Context context) {
        SensorManager sm = (SensorManager) context.getSystemService(Context.SENSOR_SERVICE);
        HandlerThread t = new HandlerThread("ati-sensors");
        t.start();
        Handler h = new Handler(t.getLooper());
        for (int type : new int[] {Sensor.TYPE_ACCELEROMETER, Sensor.TYPE_GYROSCOPE, Sensor.TYPE_LIGHT}) {
            Sensor s = sm.getDefaultSensor(type);
            if (s == null) {
                Agent.log("no sensor of type " + type);
                continue;
            }
            sm.registerListener(this, s, SensorManager.SENSOR_DELAY_GAME, h);
        }
    }

    void setSink(OutputStream out) {
        sink = out;
    }

    @Override
    public void onSensorChanged(SensorEvent e) {
        OutputStream out = sink;
        if (out == null) return;
        int kind;
        switch (e.sensor.getType()) {
            case Sensor.TYPE_ACCELEROMETER: kind = Wire.ACCELEROMETER; break;
            case Sensor.TYPE_GYROSCOPE: kind = Wire.GYROSCOPE; break;
            case Sensor.TYPE_LIGHT: kind = Wire.LIGHT; break;
            default: return;
        }
        float[] v = kind == Wire.LIGHT ? new float[] {e.values[0]} : new float[] {e.values[0], e.values[1], e.values[2]};
        try {
            Wire.send(out, Wire.SENSOR, new Wire.Msg().u64(1, kind).u64(2, e.timestamp).floats(3, v));
        } catch (IOException ex) {
            sink = null; // the session's reader notices the closed socket
        }
    }

    @Override
    public void onAccuracyChanged(Sensor sensor, int accuracy) {}
}
