#!/usr/bin/env python3
"""Retake docs/console.png: the operator console in headless Chromium on an FLSea TIFF frame,
restored live with seathru from the frame's range points, with the metric depth map and the
points drawn over it. Drives chromedriver over plain WebDriver HTTP (no Python packages).

Usage: python3 tools/console_screenshot.py [FRAME] [OUT]   (default 0005, /tmp/shot/console.png)
Needs target/release/aquadepth, chromium and chromium-driver, and ../shared/data/flsea-dev.
"""
import json, subprocess, time, urllib.request, base64, os, sys, shutil
ROOT=os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# chromedriver refuses upload paths that are not canonical (no '..').
D=os.path.realpath(os.path.join(ROOT,'..','shared','data','flsea-dev')); FR=sys.argv[1] if len(sys.argv)>1 else '0005'
srv=subprocess.Popen([os.path.join(ROOT,'target','release','aquadepth'),'serve','--addr','127.0.0.1:18181'],stdout=subprocess.DEVNULL,stderr=subprocess.DEVNULL)
drv=subprocess.Popen(['chromedriver','--port=9516'],stdout=subprocess.DEVNULL,stderr=subprocess.DEVNULL)
time.sleep(2)
def wd(method, path, body=None):
    req=urllib.request.Request('http://127.0.0.1:9516'+path, data=None if body is None else json.dumps(body).encode(), method=method, headers={'content-type':'application/json'})
    return json.loads(urllib.request.urlopen(req).read())['value']
try:
    prof='/tmp/shot/profile'; shutil.rmtree(prof, ignore_errors=True)
    caps={'capabilities':{'alwaysMatch':{'browserName':'chrome','goog:chromeOptions':{'args':['--headless','--no-sandbox','--disable-gpu','--disable-quic','--no-first-run','--disable-background-networking','--disable-component-update','--disable-sync','--window-size=1400,1060',f'--user-data-dir={prof}']}}}}
    sid=wd('POST','/session',caps)['sessionId']; S=f'/session/{sid}'
    js=lambda script: wd('POST',S+'/execute/sync',{'script':script,'args':[]})
    def wait(cond, t=60):
        end=time.time()+t
        while time.time()<end:
            if js('return '+cond): return
            time.sleep(0.3)
        raise SystemExit('timeout: '+cond)
    wd('POST',S+'/url',{'url':'http://127.0.0.1:18181/'})
    wait("document.getElementById('ready').dataset.state === 'ready' && !document.getElementById('method').disabled")
    el=lambda css: list(wd('POST',S+'/element',{'using':'css selector','value':css}).values())[0]
    sea=el("#method option[value='seathru']")
    wd('POST',S+f"/element/{sea}/click",{})
    def typ(css, text):
        e=el(css); wd('POST',S+f'/element/{e}/value',{'text':text})
    typ('#range-points', f'{D}/features/{FR}_features.csv')
    typ('#range-points-frame', '320x240')
    typ('#image-file', f'{D}/rgb/{FR}.tiff')
    run=el('#run'); wd('POST',S+f"/element/{run}/click",{})
    wait("document.getElementById('cb-unit').textContent.includes('metres') && !document.getElementById('restore-fit').hidden && document.getElementById('img-original').naturalWidth > 0")
    time.sleep(1)
    png=base64.b64decode(wd('GET',S+'/screenshot'))
    open(sys.argv[2] if len(sys.argv)>2 else '/tmp/shot/console.png','wb').write(png)
    print(js("return [document.getElementById('points-info').textContent, document.getElementById('restore-fit').textContent, document.getElementById('error').hidden]"))
    wd('DELETE',S)
finally:
    srv.terminate(); drv.terminate()
