package org.ati.agent;

import android.content.Context;
import android.content.ContextWrapper;

import java.lang.reflect.Method;

/**
 * A Context for a process started by app_process as the shell user: the system context of
 * ActivityThread, reporting package com.android.shell (whose uid 2000 holds CAMERA and the
 * high-rate sensor permission). The technique is scrcpy's FakeContext; the calls are hidden APIs,
 * reached by reflection. Not verified on a phone here (no device was available).
 */
final class ShellContext extends ContextWrapper {
    static final String PACKAGE = "com.android.shell";
    private static ShellContext instance;

    static synchronized Context get() throws ReflectiveOperationException {
        if (instance == null) {
            Class<?> at = Class.forName("android.app.ActivityThread");
            Object thread = at.getMethod("systemMain").invoke(null);
            Method m = at.getMethod("getSystemContext");
            instance = new ShellContext((Context) m.invoke(thread));
        }
        return instance;
    }

    private ShellContext(Context base) {
        super(base);
    }

    @Override
    public String getPackageName() {
        return PACKAGE;
    }

    @Override
    public String getOpPackageName() {
        return PACKAGE;
    }

    @Override
    public Context getApplicationContext() {
        return this;
    }
}
